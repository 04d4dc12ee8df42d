"""Two runs side by side: per-estimator change in WME and speed, and regression thresholds.

``compare_runs(base, new)`` pairs the jobs of two runs by (dataset, estimator). It refuses
runs that scored different pairs (another protocol, dataset fingerprint or ``--limit``) and
warns when the machines, thread counts or library versions differ, since timings then do
not compare, and, once per dataset, when its test pairs leave bins empty (a WME is then not
comparable with a full run's) or the two runs' WMEs average different bins. ``parse_fail``
reads ``--fail`` specifications:

- ``wme:5%``: fail when an estimator's WME grows by more than 5% of the base WME;
- ``wme:0.5``: ... by more than 0.5 degrees per Δt;
- ``speed:10%``: fail when its pairs/s drop by more than 10% (``speed:50``: by more than
  50 pairs/s).

With any threshold, a job that was ok in the base run and is not ok in the new one is a
regression too. A change equal to the threshold passes.

Beside the thresholds, each job that is ok in both runs gets the paired test of its WME change
(``paired.paired_change``): the 95% interval of new minus base from a paired bootstrap over
the same test pairs, stratified by bin, and whether it excludes 0 (``differs``), so a change
the thresholds let through can still be told from noise, and one they flag from a real one.
Two runs whose rows of a job are not the same pairs are refused, as other protocols are.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from hmbench.errors import HmbenchError
from hmbench.results import RUN_FILE, Run
from hmbench.results.board import dataset_labels, run_empty_bins
from hmbench.results.leaderboard import require_same_protocol
from hmbench.results.paired import paired_change

METRICS = ("wme", "speed")
#: Environment fields that, when they differ, make timings incomparable.
_MACHINE_FIELDS = ("cpu_model", "hostname", "logical_cpus", "torch_threads", "opencv_threads")
_SPEC = re.compile(r"^\s*(?P<metric>[a-z]+)\s*:\s*(?P<value>[0-9]*\.?[0-9]+)\s*(?P<pct>%?)\s*$")


class Regression(HmbenchError):
    """The new run is worse than the base beyond a ``--fail`` threshold (exit code 1)."""

    exit_code = 1


@dataclass(frozen=True)
class Threshold:
    """One ``--fail`` rule.

    Attributes:
        metric: ``"wme"`` (an increase is worse) or ``"speed"`` (pairs/s; a drop is worse).
        value: the largest tolerated worsening: percent of the base value when ``relative``,
            else degrees per Δt (wme) or pairs/s (speed).
        relative: whether ``value`` is a percentage.
    """

    metric: str
    value: float
    relative: bool

    def __str__(self) -> str:
        return f"{self.metric}:{self.value:g}{'%' if self.relative else ''}"

    def worsening(self, base: float, new: float) -> float:
        """How much worse ``new`` is than ``base`` in this rule's unit (negative: better; NaN: unknown)."""
        if not (math.isfinite(base) and math.isfinite(new)):
            return math.nan
        delta = new - base if self.metric == "wme" else base - new
        if not self.relative:
            return delta
        if base == 0:
            return 0.0 if delta <= 0 else math.inf
        return 100.0 * delta / abs(base)

    def exceeded(self, base: float, new: float) -> bool:
        """Whether ``new`` is worse than ``base`` beyond this rule; a change equal to it (to rounding) passes."""
        return self.worsening(base, new) > self.value * (1 + 1e-9) + 1e-12  # NaN compares False: unknown passes

    def describe(self, worse: float) -> str:
        what = "WME up" if self.metric == "wme" else "speed down"
        unit = "%" if self.relative else ("° per Δt" if self.metric == "wme" else " pairs/s")
        return f"{what} {worse:.3g}{unit} (allowed {self.value:g}{unit})"


def parse_fail(specs: Iterable[str]) -> list[Threshold]:
    """``["wme:5%,speed:10%", "wme:0.5"]`` -> thresholds; HmbenchError (exit 2) on a malformed spec."""
    out: list[Threshold] = []
    for spec in specs:
        for part in spec.split(","):
            if not part.strip():
                continue
            m = _SPEC.match(part.lower())
            if m is None or m["metric"] not in METRICS:
                raise HmbenchError(f"--fail {part.strip()!r} is not METRIC:VALUE[%]",
                                   hint="e.g. --fail wme:5% (relative), --fail wme:0.5 (degrees per Δt), "
                                        "--fail speed:10% (pairs/s drop)")
            out.append(Threshold(m["metric"], float(m["value"]), bool(m["pct"])))
    return out


@dataclass
class Row:
    """One estimator on one dataset in both runs (or in one of them).

    WME in degrees per Δt, speed in pairs/s; NaN where a run has no value.
    """

    dataset: str
    estimator: str
    base_status: str | None
    new_status: str | None
    base_wme_deg: float = math.nan
    new_wme_deg: float = math.nan
    base_pairs_per_s: float = math.nan
    new_pairs_per_s: float = math.nan
    regressions: list[str] = field(default_factory=list)
    #: The paired bootstrap 95% interval of the WME change (new minus base), degrees per Δt; NaN when
    #: the job is not ok in both runs.
    wme_change_ci95_deg: tuple[float, float] = (math.nan, math.nan)
    #: Whether that interval excludes 0; None when there is none.
    differs: bool | None = None

    @property
    def wme_change_deg(self) -> float:
        return self.new_wme_deg - self.base_wme_deg

    @property
    def wme_change_pct(self) -> float:
        return _pct(self.base_wme_deg, self.new_wme_deg)

    @property
    def speed_change_pct(self) -> float:
        return _pct(self.base_pairs_per_s, self.new_pairs_per_s)

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": self.dataset, "estimator": self.estimator, "base_status": self.base_status,
                "new_status": self.new_status, "base_wme_deg": _json(self.base_wme_deg),
                "new_wme_deg": _json(self.new_wme_deg), "wme_change_deg": _json(self.wme_change_deg),
                "wme_change_pct": _json(self.wme_change_pct), "base_pairs_per_s": _json(self.base_pairs_per_s),
                "new_pairs_per_s": _json(self.new_pairs_per_s), "speed_change_pct": _json(self.speed_change_pct),
                "wme_change_ci95_deg": [_json(v) for v in self.wme_change_ci95_deg], "differs": self.differs,
                "regressions": list(self.regressions)}


@dataclass
class Comparison:
    """The outcome of ``compare_runs``: rows, warnings and which thresholds were applied."""

    rows: list[Row]
    warnings: list[str]
    thresholds: list[Threshold]

    @property
    def regressions(self) -> list[Row]:
        return [r for r in self.rows if r.regressions]


def compare_runs(base: Run, new: Run, thresholds: Iterable[Threshold] = ()) -> Comparison:
    """Pair the jobs of ``base`` and ``new`` and judge them against ``thresholds``.

    Raises:
        HmbenchError: the runs used different protocols, a shared dataset has another
            fingerprint, the runs had different ``--limit``, or a job's rows are of other pairs
            in one run than in the other (they scored different pairs).
    """
    thresholds = list(thresholds)
    require_same_protocol([(base.path / RUN_FILE, base.meta), (new.path / RUN_FILE, new.meta)])
    _require_same_pairs(base, new)
    base_jobs, new_jobs = _jobs(base), _jobs(new)
    rows: list[Row] = []
    for key in [*base_jobs, *(k for k in new_jobs if k not in base_jobs)]:
        b, n = base_jobs.get(key), new_jobs.get(key)
        row = Row(dataset=key[0], estimator=key[1], base_status=None if b is None else b["status"],
                  new_status=None if n is None else n["status"])
        if b is not None:
            row.base_wme_deg, row.base_pairs_per_s = b["wme_deg"], b["pairs_per_s"]
        if n is not None:
            row.new_wme_deg, row.new_pairs_per_s = n["wme_deg"], n["pairs_per_s"]
        if thresholds and b is not None and n is not None:
            row.regressions = _judge(row, thresholds)
        if row.base_status == "ok" and row.new_status == "ok":
            _paired_test(row, base, new)
        rows.append(row)
    warnings = (bin_warnings(base.meta, new.meta) + environment_warnings(base.meta, new.meta)
                + track_warnings(base.meta, new.meta))
    return Comparison(rows=rows, warnings=warnings, thresholds=thresholds)


def _paired_test(row: Row, base: Run, new: Run) -> None:
    """``row``'s paired interval of the WME change, from the two runs' predictions of the job."""
    def rows_of(run: Run) -> Any:
        table = run.predictions
        return table[(table["estimator"] == row.estimator) & (table["dataset"] == row.dataset)]

    seed = base.meta.get("seed")
    diff = paired_change(row.dataset, row.estimator, rows_of(base), rows_of(new), base.protocol.bin_edges_deg,
                         seed if isinstance(seed, int) else 0)
    if diff is None:
        raise HmbenchError(f"{row.estimator} on {row.dataset} was scored on other pairs in {new.path / RUN_FILE} than "
                           f"in {base.path / RUN_FILE}: the paired comparison needs the same pairs",
                           hint="compare runs of the same dataset, protocol and --limit")
    row.wme_change_ci95_deg, row.differs = diff.ci95_deg, diff.differs


def _judge(row: Row, thresholds: list[Threshold]) -> list[str]:
    if row.base_status == "ok" and row.new_status != "ok":
        return [f"was ok, now {row.new_status}"]
    found = []
    for t in thresholds:
        base, new = ((row.base_wme_deg, row.new_wme_deg) if t.metric == "wme"
                     else (row.base_pairs_per_s, row.new_pairs_per_s))
        if t.exceeded(base, new):
            found.append(t.describe(t.worsening(base, new)))
    return found


def bin_warnings(base_meta: dict[str, Any], new_meta: dict[str, Any]) -> list[str]:
    """Once per dataset: when its test pairs leave bins empty (its WMEs are not comparable with a full
    run's), and when the two runs' WMEs average different bins."""
    warnings = []
    for label in dict.fromkeys([*dataset_labels(base_meta), *dataset_labels(new_meta)]):
        (b_empty, b_used), (n_empty, n_used) = run_empty_bins(base_meta, label), run_empty_bins(new_meta, label)
        if b_used and n_used and b_used != n_used:
            warnings.append(f"{label}: the runs' WMEs average different bins (base: {', '.join(b_used)}; new: "
                            f"{', '.join(n_used)}): their difference is not a change of the estimator alone")
        if b_empty is not None and n_empty is not None and b_empty.empty == n_empty.empty:
            warnings.append(f"{label}: in both runs the test pairs leave {b_empty.what()}: their WMEs are not "
                            f"comparable with a full run's; to compare, {b_empty.advice()}")
            continue
        for which, empty in (("base", b_empty), ("new", n_empty)):
            if empty is not None:
                warnings.append(f"{label}: in the {which} run the test pairs leave {empty.what()}: its WME is not "
                                f"comparable with a full run's; to compare, {empty.advice()}")
    return warnings


def environment_warnings(base_meta: dict[str, Any], new_meta: dict[str, Any]) -> list[str]:
    """Why the two runs' timings may not compare: other machine, threads, device or library versions."""
    b_env, n_env = base_meta.get("environment") or {}, new_meta.get("environment") or {}
    warnings = []
    machine = [f"{k} {b_env.get(k)!r} vs {n_env.get(k)!r}" for k in _MACHINE_FIELDS if b_env.get(k) != n_env.get(k)]
    if base_meta.get("device") != new_meta.get("device"):
        machine.append(f"device {base_meta.get('device')!r} vs {new_meta.get('device')!r}")
    if machine:
        warnings.append(f"the runs come from different machines or settings ({'; '.join(machine)}): "
                        "their timings do not compare")
    b_ver, n_ver = b_env.get("versions") or {}, n_env.get("versions") or {}
    libs = [f"{k} {b_ver.get(k)} vs {n_ver.get(k)}" for k in sorted(set(b_ver) | set(n_ver))
            if k != "hmbench" and b_ver.get(k) != n_ver.get(k)]
    if libs:
        warnings.append(f"library versions differ ({'; '.join(libs)}): timings, and possibly errors, do not compare")
    return warnings


def track_warnings(base_meta: dict[str, Any], new_meta: dict[str, Any]) -> list[str]:
    """A warning when the compared jobs span the two-frame and the clip track (``input_frames``)."""
    frames: dict[str, set[int]] = {}
    changed = []
    seen: dict[tuple[str, str], int] = {}
    for meta in (base_meta, new_meta):
        for job in meta.get("results") or []:
            n = int(job.get("input_frames") or 2)
            frames.setdefault(str(job.get("estimator")), set()).add(n)
            key = (str(job.get("dataset")), str(job.get("estimator")))
            if key in seen and seen[key] != n:
                changed.append(f"{key[1]} on {key[0]} ({seen[key]} vs {n} frames)")
            seen.setdefault(key, n)
    clip = sorted(name for name, ns in frames.items() if max(ns) > 2)
    pair = sorted(name for name, ns in frames.items() if min(ns) <= 2)
    warnings = []
    if clip and pair:
        warnings.append(f"the comparison spans both tracks: clip estimators ({', '.join(clip)}) see every frame of a "
                        f"pair, more input than the two-frame estimators ({', '.join(pair)}) and the paper's methods")
    if changed:
        warnings.append(f"jobs changed track between the runs: {'; '.join(changed)}")
    return warnings


def _require_same_pairs(base: Run, new: Run) -> None:
    b_path, n_path = base.path / RUN_FILE, new.path / RUN_FILE
    if base.meta.get("limit") != new.meta.get("limit"):
        raise HmbenchError(f"{n_path} ran with --limit {new.meta.get('limit')} but {b_path} with --limit "
                           f"{base.meta.get('limit')}: they scored different pairs",
                           hint="compare runs made with the same --limit")
    b_data, n_data = base.meta.get("datasets") or {}, new.meta.get("datasets") or {}
    for label in set(b_data) & set(n_data):
        b_fp, n_fp = (b_data[label] or {}).get("fingerprint"), (n_data[label] or {}).get("fingerprint")
        if b_fp != n_fp:
            raise HmbenchError(f"dataset {label} has fingerprint {n_fp} in {n_path} but {b_fp} in {b_path}: "
                               "the runs scored different pairs",
                               hint="compare runs of the same dataset version and configuration")


def _jobs(run: Run) -> dict[tuple[str, str], dict[str, Any]]:
    """(dataset, estimator) -> ``status``, ``wme_deg``, ``pairs_per_s``; the last job wins if repeated."""
    jobs = {}
    for rec in run.results.to_dict("records"):
        ok = rec["status"] == "ok"
        jobs[(str(rec["dataset"]), str(rec["estimator"]))] = {
            "status": str(rec["status"]),
            "wme_deg": float(rec["wme_deg"]) if ok else math.nan,
            "pairs_per_s": float(rec["pairs_per_s"]) if ok else math.nan,
        }
    return jobs


def _pct(base: float, new: float) -> float:
    if not (math.isfinite(base) and math.isfinite(new)) or base == 0:
        return math.nan
    return 100.0 * (new - base) / abs(base)


def _json(value: float) -> float | None:
    return value if math.isfinite(value) else None
