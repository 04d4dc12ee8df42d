"""Several training seeds (``--seeds``): which estimators train once per seed, and the jobs a run makes of them.

An estimator trains from a seed when its factory names ``seed`` (``options.option_names``: the
seed reaches it as ``--seed`` does) and it trains (``Estimator.trainable``; not one given
``--weights``). With ``--seeds S1,S2,...`` each such estimator is one job per seed
(``JobSpec.seed``), built with that seed (``plan_for``) and so trained and cached under its
own key, exactly as ``--seed S`` would; every other estimator runs once, built with the
first seed. ``--ensemble`` adds one job per seeded estimator (``JobSpec.ensemble``) that
trains nothing: ``engine.ensemble`` makes it of its seeds' predictions. ``parse_seeds`` and
``check_plan`` refuse bad input before anything trains; ``notices`` tell the user which
estimators ``--seeds`` does not reach.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from hmbench.engine import options
from hmbench.engine.plan import RunPlan
from hmbench.errors import HmbenchError
from hmbench.registry import Entry
from hmbench.results.integrity import row_name

#: Seeds are what numpy's and torch's generators take: 0 to 2**32 - 1.
MAX_SEED = 2**32 - 1
_EXAMPLE = "e.g. --seeds 0,1,2"


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``: distinct whole numbers from 0 to ``MAX_SEED``, in the order given.

    Raises:
        HmbenchError: nothing given, a value that is not a whole number in range, or a seed
            given twice (it would train and score the same model twice).
    """
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise HmbenchError(f"--seeds {text!r} names no seed", hint=_EXAMPLE)
    seeds: list[int] = []
    for part in parts:
        if not part.isdigit():
            what = "an empty entry" if not part else f"{part!r} is not a whole number of 0 or more"
            raise HmbenchError(f"--seeds {text}: {what}", hint=f"comma-separated seeds, {_EXAMPLE}")
        seed = int(part)
        if seed > MAX_SEED:
            raise HmbenchError(f"--seeds {text}: {seed} is larger than {MAX_SEED}", hint=_EXAMPLE)
        if seed in seeds:
            once = ",".join(str(s) for s in seeds)
            raise HmbenchError(f"--seeds {text}: seed {seed} is given twice; each seed trains and scores its own "
                               "model, so a repeat would count one model twice",
                               hint=f"give each seed once, e.g. --seeds {once}")
        seeds.append(seed)
    return tuple(seeds)


def check_plan(plan: RunPlan) -> None:
    """Refuse a plan whose seeds cannot run: ``--ensemble`` without two seeds, a seed given twice.

    Raises:
        HmbenchError: before anything is written or trained.
    """
    if len(set(plan.seeds)) != len(plan.seeds):
        raise HmbenchError(f"seeds {list(plan.seeds)}: a seed is given twice", hint="give each seed once")
    if plan.ensemble and len(plan.seeds) < 2:
        given = "one seed" if len(plan.seeds) == 1 else "no --seeds"
        raise HmbenchError(f"--ensemble makes one model of several seeds' models, and this run has {given}",
                           hint="add --seeds with two or more seeds, e.g. --seeds 0,1,2 --ensemble")


@dataclass(frozen=True)
class JobSpec:
    """One job of a run per dataset: an estimator, and which of its seeds or whether its seed ensemble.

    Attributes:
        entry: the estimator's registry entry.
        seed: the training seed of one of several seeds' jobs; None for the one job of a
            one-seed run or of an estimator that does not train from a seed.
        ensemble: the seeds of a seed ensemble's job (empty for every other job).
    """

    entry: Entry
    seed: int | None = None
    ensemble: tuple[int, ...] = ()

    @property
    def label(self) -> str:
        """The job's name in run.json's labels and predictions.csv (``JobResult.label``)."""
        return row_name({"estimator": self.entry.name, "seed": self.seed,
                         "ensemble": {"seeds": list(self.ensemble)} if self.ensemble else None})


def seeded(entry: Entry, plan: RunPlan) -> bool:
    """Whether ``entry`` trains from a seed with the plan's options (a broken one: no; its job says why)."""
    try:
        factory, kwargs = options.estimator_recipe(entry, plan.estimator_options)
        return "seed" in kwargs and factory(**kwargs).trainable
    except Exception:  # the job's own set-up records the failure
        return False


def job_specs(plan: RunPlan) -> list[JobSpec]:
    """The jobs of ``plan`` on each dataset, in order: each estimator once, or once per seed (then its ensemble)."""
    if len(plan.seeds) < 2:
        return [JobSpec(entry) for entry in plan.estimators]
    specs: list[JobSpec] = []
    for entry in plan.estimators:
        if not seeded(entry, plan):
            specs.append(JobSpec(entry))
            continue
        specs += [JobSpec(entry, seed) for seed in plan.seeds]
        if plan.ensemble:
            specs.append(JobSpec(entry, ensemble=plan.seeds))
    return specs


def plan_for(plan: RunPlan, seed: int | None) -> RunPlan:
    """``plan`` with ``seed`` in the options every estimator gets (what ``--seed SEED`` would give); itself for None.

    The run's own ``seed`` (its bootstrap's) stays.
    """
    if seed is None:
        return plan
    general = {**plan.estimator_options.get("*", {}), "seed": seed}
    return dataclasses.replace(plan, estimator_options={**plan.estimator_options, "*": general})


def notices(plan: RunPlan, specs: list[JobSpec]) -> list[str]:
    """What to tell the user before anything trains: the estimators ``--seeds`` does not reach."""
    if len(plan.seeds) < 2:
        return []
    listed = ",".join(str(s) for s in plan.seeds)
    once = list(dict.fromkeys(s.entry.name for s in specs if s.seed is None and not s.ensemble))
    if not any(s.seed is not None for s in specs):
        extra = "; --ensemble makes no ensemble" if plan.ensemble else ""
        return [f"--seeds {listed}: none of the selected estimators trains from a seed, so each runs once{extra}"]
    if once:
        return [f"--seeds {listed}: {', '.join(once)} do{'es' if len(once) == 1 else ''} not train from a seed: "
                f"{'it runs' if len(once) == 1 else 'each runs'} once (the leaderboard says so)"]
    return []
