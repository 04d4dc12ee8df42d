"""Writes the one-seed golden files of ``tests/test_seeds_golden.py`` (run once, at main ce7256c).

A one-seed run (the paper's way, as ``make run``) of real estimators at the tiny profile and
deterministic fakes, and how the leaderboard rendered it before ``--seeds`` existed: the test
renders the same run.json with today's code and wants the same bytes. Run from the repository
root: ``.venv/bin/python -m tests.golden.make_one_seed``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from rich.console import Console

from hmbench import plugins
from hmbench.engine import runner
from hmbench.protocol import Protocol
from hmbench.results import exports, leaderboard, terminal
from hmbench.results.board import grouped
from tests import fakes

HERE = Path(__file__).resolve().parent / "one_seed"
ESTIMATORS = "zero,linreg,vgg-flow,counting-mean,raises-on-some,abstains,broken"
DATASETS = "synthetic:lab:train_pairs=64:test_pairs=32,every-bin:110"
WIDTHS = (100, 240)


def render(meta: dict) -> dict[str, str]:
    """Every rendering of a run's leaderboards, by file name."""
    sources = [(None, meta)]
    out = {"leaderboard.md": leaderboard.markdown_report(meta, with_paper=True),
           "board.txt": "\n".join(terminal.plain(board) for _, board in grouped(sources)),
           "board.json": exports.to_json(sources), "board.csv": exports.to_csv(sources)}
    for width in WIDTHS:
        console = Console(width=width, record=True, file=open("/dev/null", "w"), color_system=None)
        for _, board in grouped(sources):
            console.print(terminal.fitted(board, width))
        out[f"fitted-{width}.txt"] = console.export_text()
    return out


def main() -> None:
    estimators = (fakes.CountingMean, fakes.RaisesOnSome, fakes.Abstains, fakes.Broken)
    with fakes.registered("golden", estimators=estimators, datasets=(fakes.EveryBinDataset,)):
        registry, datasets = plugins.estimator_registry(), plugins.dataset_registry()
        with tempfile.TemporaryDirectory() as tmp:
            plan = runner.RunPlan(
                estimators=registry.select(ESTIMATORS),
                datasets=[(datasets.get(n), a) for n, a in runner.parse_dataset_specs(DATASETS)],
                protocol=Protocol(), out_dir=Path(tmp) / "run", estimator_options={"*": {"seed": 0, "profile": "tiny"}},
                command=["hmbench", "run", "-e", ESTIMATORS, "-d", DATASETS, "--profile", "tiny"], threads=1)
            runner.run(plan)
            meta = json.loads((Path(tmp) / "run" / "run.json").read_text())
            if HERE.exists():
                shutil.rmtree(HERE)
            HERE.mkdir(parents=True)
            shutil.copy(Path(tmp) / "run" / "run.json", HERE / "run.json")
            for name, text in render(meta).items():
                (HERE / name).write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
