"""Estimator options: from the command line to keyword arguments, and the estimator built from them.

Options are a dict by estimator name, ``"*"`` holding the ones meant for every estimator:
``{"*": {"seed": 0, "profile": "cpu"}, "vgg-flow": {"weights": "w.pt"}}``.

- Options under ``"*"`` (``--seed``, ``--profile`` and the options plugins register for
  ``run`` and ``train``, see ``hookspecs.register_run_options``) go to every estimator
  whose factory names them explicitly, never to ``**kwargs``: an estimator that does not
  take ``profile`` is built as if no ``--profile`` was given.
- Options under an estimator's name (``--option NAME.KEY=VALUE``, ``--weights``) were asked
  for by name and are always passed.

Before anything runs, ``check`` holds both against what each estimator declares
(``Estimator.options``, see ``hmbench.option_schema``): an undeclared name is refused with
the closest declared one, a value is converted and range-checked. An estimator that
declares nothing and takes ``**kwargs`` gets its named options as given, with a warning.
The runner builds estimators with ``construct_estimator``; workers of other executors call
the same ``estimator_recipe``.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.option_schema import EstimatorOption, check_given, derived_options
from hmbench.registry import Entry

#: ``{estimator name or "*": {keyword: value}}``.
Options = dict[str, dict[str, Any]]


def construct_estimator(entry: Entry, options: Options) -> Estimator:
    """``entry``'s factory called with the options meant for it that its signature names."""
    factory, kwargs = estimator_recipe(entry, options)
    return factory(**kwargs)


def estimator_recipe(entry: Entry, options: Options) -> tuple[Callable[..., Estimator], dict[str, Any]]:
    """The factory and keyword arguments ``construct_estimator`` calls (what a worker calls too)."""
    general = options.get("*", {})
    named = option_names(entry) if general else set()
    return entry.load(), {**{k: v for k, v in general.items() if k in named}, **options.get(entry.name, {})}


def option_names(entry: Entry) -> set[str]:
    """The keyword parameters ``entry``'s factory names explicitly (``**kwargs`` not counted)."""
    try:
        params = inspect.signature(entry.load()).parameters
    except Exception:  # no introspectable signature, or a broken plugin (its job reports that)
        return set()
    return {n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def declared(factory: Callable[..., Any]) -> dict[str, EstimatorOption] | None:
    """The options ``factory`` declares (``Estimator.declared_options``), or those its signature
    names for a factory that is not an ``Estimator``; None when they cannot be known."""
    own = getattr(factory, "declared_options", None)
    return own() if callable(own) else derived_options(factory)


def check(entries: Sequence[Entry], options: Options) -> tuple[Options, list[str]]:
    """``options`` checked against what each selected estimator declares, before anything runs.

    Returns the options with every named value converted (``EstimatorOption.convert``), and
    warnings: named options of an estimator whose options cannot be known, passed as given.

    Raises:
        HmbenchError: options for an estimator that is not selected; an estimator that cannot
            be imported (naming its plugin); an option it does not declare (with the closest
            one), or a value it does not allow (with the allowed values).
    """
    selected = {entry.name: entry for entry in entries}
    for name in options:
        if name != "*" and name not in selected:
            key = next(iter(options[name]), "KEY")
            _check_selected("--option", f"{name}.{key}", name, list(selected))
    checked: Options = {"*": dict(options.get("*", {}))}
    warnings: list[str] = []
    for entry in entries:
        schema = declared(entry.load())
        given = options.get(entry.name, {})
        if given and schema is None:
            keys = ", ".join(f"{entry.name}.{key}" for key in given)
            warnings.append(f"{entry.name} (plugin {entry.plugin}) declares no options, so --option {keys} could "
                            f"not be checked; passed as given")
        elif given:
            given = {key: _checked_one(entry.name, schema or {}, key, value) for key, value in given.items()}
        if given:
            checked[entry.name] = given
        general = {key: value for key, value in checked["*"].items() if key in option_names(entry)}
        if schema and general:  # --seed, --profile and plugins' flags, for those that take them
            check_given(entry.name, {k: o for k, o in schema.items() if k in general}, general)
    return checked, warnings


def _checked_one(name: str, schema: dict[str, EstimatorOption], key: str, value: Any) -> Any:
    """One ``--option NAME.KEY=VALUE``, converted; its error names the spec and the allowed values."""
    spec = f"--option {name}.{key}={json.dumps(value, default=str)}"
    if key not in schema:
        try:
            check_given(name, schema, {key: value})
        except HmbenchError as exc:
            raise HmbenchError(f"{spec}: {exc}", hint=exc.hint) from None
    option = schema[key]
    try:
        return option.convert(value)
    except ValueError as exc:
        raise HmbenchError(f"{spec}: {key} {exc}", hint=f"{key}: {option.help or 'see the estimator'}; default "
                                                          f"{json.dumps(option.default, default=str)}") from None


def parse_value(raw: str) -> Any:
    """An option's value: JSON when it parses (numbers, true/false, null, lists), else the text."""
    try:
        return json.loads(raw)
    except ValueError:
        return raw


def from_command_line(entries: Sequence[Entry], *, seed: int, profile: str | None = None,
                      named: Iterable[str] = (), weights: Iterable[str] = (),
                      shared: Mapping[str, Any] | None = None) -> Options:
    """The options of ``hmbench run``/``train`` for the selected estimators ``entries``.

    Args:
        seed, profile: ``--seed`` and ``--profile`` (None: each estimator's default).
        named: ``--option NAME.KEY=VALUE`` specs, for the estimator NAME.
        weights: ``--weights PATH`` (for the one selected estimator that takes weights) or
            ``--weights NAME=PATH`` specs.
        shared: plugin-registered options by keyword (None values are left out).

    Raises:
        HmbenchError: a spec is malformed, names an estimator that is not selected, or a
            weights file is missing.
    """
    options: Options = {"*": {"seed": seed, **({} if profile is None else {"profile": profile}),
                              **{k: v for k, v in (shared or {}).items() if v is not None}}}
    selected = [e.name for e in entries]
    for spec in named:
        target, eq, raw = spec.partition("=")
        name, dot, key = target.partition(".")
        if not (eq and dot and name and key):
            raise HmbenchError(f"--option {spec!r} is not NAME.KEY=VALUE",
                               hint="e.g. --option kornia-rotation.assume_hfov_deg=70")
        _check_selected("--option", spec, name, selected)
        options.setdefault(name, {})[key] = parse_value(raw)
    for spec in weights:
        name, path = _weights_target(spec, entries)
        if not Path(path).is_file():
            raise HmbenchError(f"--weights {spec}: no file at {path}", hint="give the path of a checkpoint file")
        options.setdefault(name, {})["weights"] = path
    return options


def _check_selected(flag: str, spec: str, name: str, selected: list[str]) -> None:
    if name not in selected:
        raise HmbenchError(f"{flag} {spec}: {name!r} is not among the selected estimators",
                           hint=f"selected: {', '.join(selected)}")


def _weights_target(spec: str, entries: Sequence[Entry]) -> tuple[str, str]:
    """(estimator name, path) of a ``--weights`` spec."""
    name, sep, path = spec.partition("=")
    if sep:
        _check_selected("--weights", spec, name, [e.name for e in entries])
        return name, path
    takers = [e.name for e in entries if "weights" in option_names(e)]
    if len(takers) != 1:
        raise HmbenchError(f"--weights {spec} fits one learned estimator, but {len(takers)} of the selected "
                           f"take weights" + (f" ({', '.join(takers)})" if takers else ""),
                           hint="write --weights NAME=PATH, or select one estimator with --estimators")
    return takers[0], spec
