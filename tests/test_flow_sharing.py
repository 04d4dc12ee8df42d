"""Flows shared by the estimators of a run (``hmbench.flow.pair_flow``, ``SharedFlows``)."""

import numpy as np
import pytest

from hmbench import flow
from hmbench.engine.evaluation import evaluate
from hmbench.estimator import Estimator
from tests.helpers_images import RotatingScene, shifted_pair


def _pairs(n=4):
    scene = RotatingScene(seed=3)
    return [scene.pair(np.radians([0.5 * k, 1.0, 0.0])) for k in range(n)]


def test_pair_flow_is_dense_flow_read_only_with_or_without_sharing():
    pair = shifted_pair((2, -1))
    plain = flow.pair_flow(pair.first, pair.second)
    with flow.sharing(flow.SharedFlows(1 << 30)):
        shared = flow.pair_flow(pair.first, pair.second)
    for f in (plain, shared):
        np.testing.assert_array_equal(f, flow.dense_flow(pair.first, pair.second))
        assert not f.flags.writeable  # one estimator cannot change what another reads
        with pytest.raises(ValueError):
            f[0, 0, 0] = 1.0


def test_a_flow_is_computed_once_for_copies_of_the_same_frames_and_charged_to_its_readers():
    shared = flow.SharedFlows(1 << 30)
    pairs = _pairs()
    with flow.sharing(shared):
        first = flow.pair_flow_batch([p.first for p in pairs], [p.second for p in pairs])
        assert flow.charged() == (0.0, 0.0)
        # re-rendered frames: equal content, other arrays; RGB or its grey give the same key
        again = flow.pair_flow_batch([flow.grey(p.first.copy()) for p in pairs], [p.second.copy() for p in pairs])
        cpu_s, wall_s = flow.charged()
    np.testing.assert_array_equal(first, again)
    assert (shared.misses, shared.hits) == (4, 4)
    assert cpu_s > 0 and wall_s > 0
    assert flow.charged() == (0.0, 0.0)  # outside the block nothing is shared or charged
    assert flow.pair_flow(pairs[0].first, pairs[0].second).flags.writeable is False


def test_the_method_is_part_of_the_key_and_the_budget_is_kept():
    pair = shifted_pair((1, 1))
    one_flow = 128 * 128 * 2 * 4
    shared = flow.SharedFlows(one_flow)
    with flow.sharing(shared):
        flow.pair_flow(pair.first, pair.second, "dis")
        flow.pair_flow(pair.first, pair.second, "dis-fast")  # over budget: computed, not kept
        flow.pair_flow(pair.first, pair.second, "dis-fast")
        flow.pair_flow(pair.first, pair.second, "dis")
    assert shared.nbytes == one_flow
    assert (shared.misses, shared.hits) == (3, 1)
    nothing = flow.SharedFlows(0)
    with flow.sharing(nothing):
        flow.pair_flow(pair.first, pair.second)
        flow.pair_flow(pair.first, pair.second)
    assert (nothing.misses, nothing.hits, nothing.nbytes) == (2, 0, 0)


class _FlowReader(Estimator):
    name = "flow-reader"

    def estimate_batch(self, pairs):
        flows = flow.pair_flow_batch([p.first for p in pairs], [p.second for p in pairs])
        return np.linalg.norm(flows, axis=-1).mean(axis=(1, 2))


def test_an_estimator_that_reads_shared_flows_is_timed_as_if_it_computed_them():
    pairs = _pairs(8)
    shared = flow.SharedFlows(1 << 30)
    with flow.sharing(shared):
        alone = evaluate(_FlowReader(), pairs, batch_size=8)
        # pretend each flow took a second to compute: the reader of the shared flows is charged it
        shared._entries = {k: (f, 1.0, 1.0) for k, (f, _, _) in shared._entries.items()}
        reader = evaluate(_FlowReader(), pairs, batch_size=8)
    np.testing.assert_array_equal(alone.prediction_deg_s, reader.prediction_deg_s)
    assert shared.hits == 8
    assert reader.batch_cpu_s[0] >= 8.0
    assert reader.batch_wall_s[0] >= 8.0 / flow.pool_threads()


class _FlowReaderB(_FlowReader):
    name = "flow-reader-b"


def test_a_run_computes_each_test_pair_flow_once_for_all_its_estimators(tmp_path, monkeypatch):
    import types

    import hmbench
    from hmbench import plugins
    from hmbench.engine import runner
    from hmbench.protocol import Protocol
    from tests import fakes

    module = types.ModuleType("flow_readers")
    module.register_estimators = hmbench.hookimpl(lambda register: [register(_FlowReader), register(_FlowReaderB)])
    module.register_datasets = hmbench.hookimpl(lambda register: register(fakes.TinyDataset))
    plugins.register_plugin(module, "flow_readers")
    calls = []
    real = flow.dense_flow
    monkeypatch.setattr(flow, "dense_flow", lambda a, b, method="dis": calls.append(method) or real(a, b, method))
    try:
        def run(out, **kw):
            plan = runner.RunPlan(
                estimators=plugins.estimator_registry().select("flow-reader,flow-reader-b"),
                datasets=[(plugins.dataset_registry().get("tiny"), "30")],
                protocol=Protocol(width=32, height=32), out_dir=tmp_path / out, **kw)
            return runner.run(plan)[1]

        shared = run("shared")
        assert len(calls) == 30  # the second estimator read the first one's flows
        calls.clear()
        alone = run("alone", pair_cache_mb=0)  # no budget: every estimator computes its own
        assert len(calls) == 60
    finally:
        plugins.unregister_plugin("flow_readers")
    assert [r.status for r in shared] == ["ok", "ok"]
    assert [r.wme_deg for r in shared] == [r.wme_deg for r in alone]
