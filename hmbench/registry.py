"""Name -> estimator/dataset factory, with lazy "module:attr" targets, aliases and collisions."""

from __future__ import annotations

import difflib
import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hmbench.errors import HmbenchError


@dataclass
class Entry:
    """One registered estimator or dataset.

    ``target`` is the factory itself or a ``"module:attr"`` string imported on first use.
    """

    name: str
    kind: str
    target: Any
    plugin: str
    aliases: tuple[str, ...] = ()
    declared_needs: frozenset[str] | None = None
    declared_summary: str | None = None
    _loaded: Any = field(default=None, repr=False)

    @property
    def lazy(self) -> bool:
        return isinstance(self.target, str)

    def load(self) -> Callable[..., Any]:
        """The factory, importing a lazy target now. Import errors name the plugin."""
        if self._loaded is None:
            if not self.lazy:
                self._loaded = self.target
            else:
                module_name, _, attr = self.target.partition(":")
                try:
                    obj: Any = importlib.import_module(module_name)
                    for part in attr.split("."):
                        obj = getattr(obj, part)
                except Exception as exc:  # a broken plugin must not read as a bug in hmbench
                    raise HmbenchError(
                        f"{self.kind} {self.name!r} (plugin {self.plugin}) could not be imported "
                        f"from {self.target!r}: {type(exc).__name__}: {exc}",
                        hint=f"check that plugin {self.plugin} and its dependencies are installed",
                    ) from exc
                self._loaded = obj
        factory: Callable[..., Any] = self._loaded
        return factory

    @property
    def needs(self) -> frozenset[str] | None:
        """What the estimator needs, without importing a lazy target (None if unknown)."""
        if self.declared_needs is not None:
            return self.declared_needs
        if self.lazy and self._loaded is None:
            return None
        return frozenset(getattr(self.load(), "needs", frozenset()))

    @property
    def summary(self) -> str:
        if self.declared_summary:
            return self.declared_summary
        if self.lazy and self._loaded is None:
            return ""
        doc = inspect.getdoc(self.load()) or ""
        return doc.strip().splitlines()[0] if doc.strip() else ""


class Registry:
    """Entries of one kind (``"estimator"`` or ``"dataset"``) from all plugins."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.entries: dict[str, Entry] = {}
        self.alias_to_name: dict[str, str] = {}
        # name -> plugins that registered it; a name with two or more cannot be used.
        self.collisions: dict[str, list[str]] = {}
        # (what failed, the fix) of each plugin that failed to load: what it registers is missing.
        self.unavailable: list[tuple[str, str | None]] = []

    def register_callback(self, plugin: str) -> Callable[..., None]:
        """The ``register`` function handed to plugin ``plugin``'s hook."""

        def register(target: Any, name: str | None = None, *, aliases: tuple[str, ...] | list[str] = (),
                     needs: set[str] | frozenset[str] | None = None, summary: str | None = None) -> None:
            if isinstance(target, str):
                if not name:
                    raise HmbenchError(
                        f"plugin {plugin} registered the lazy {self.kind} {target!r} without a name",
                        hint="pass name=... when registering a 'module:attr' string")
                if ":" not in target:
                    raise HmbenchError(f"plugin {plugin}: lazy target {target!r} is not of the form 'module:attr'")
            else:
                name = name or getattr(target, "name", "")
                if not name:
                    raise HmbenchError(f"plugin {plugin} registered {target!r} without a name",
                                       hint="set the class attribute `name` or pass name=...")
            self._add(Entry(name=name, kind=self.kind, target=target, plugin=plugin, aliases=tuple(aliases),
                            declared_needs=None if needs is None else frozenset(needs),
                            declared_summary=summary))

        return register

    def _add(self, entry: Entry) -> None:
        for key in (entry.name, *entry.aliases):
            owner = self._owner(key)
            if owner is not None:
                self.collisions.setdefault(key, [owner]).append(entry.plugin)
        self.entries.setdefault(entry.name, entry)
        for alias in entry.aliases:
            self.alias_to_name.setdefault(alias, entry.name)

    def _owner(self, key: str) -> str | None:
        if key in self.entries:
            return self.entries[key].plugin
        if key in self.alias_to_name:
            return self.entries[self.alias_to_name[key]].plugin
        return None

    def names(self) -> list[str]:
        return sorted(self.entries)

    def get(self, name: str) -> Entry:
        """The entry for ``name`` or an alias; unknown or colliding names are user errors."""
        if name in self.collisions:
            plugins = ", ".join(self.collisions[name])
            raise HmbenchError(f"{self.kind} name {name!r} is registered by more than one plugin: {plugins}",
                               hint="uninstall one of them, or restrict plugins with HMBENCH_LOAD_PLUGINS")
        key = self.alias_to_name.get(name, name)
        if key not in self.entries:
            valid = self.names()
            close = difflib.get_close_matches(name, valid + list(self.alias_to_name), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            if self.unavailable and not close:  # it may be what a broken plugin would have registered
                failures = "; ".join(failure for failure, _ in self.unavailable)
                fixes = "; ".join(fix for _, fix in self.unavailable if fix)
                raise HmbenchError(f"unknown {self.kind} {name!r}; {failures}",
                                   hint=f"{fixes + '. ' if fixes else ''}Valid {self.kind}s now: "
                                        f"{', '.join(valid) or '(none)'}")
            raise HmbenchError(f"unknown {self.kind} {name!r}",
                               hint=f"{hint}valid {self.kind}s: {', '.join(valid) or '(none)'}")
        return self.entries[key]

    def select(self, spec: str) -> list[Entry]:
        """Entries for ``"all"`` or a comma-separated list of names (order kept, no repeats)."""
        if spec.strip() == "all":
            return [self.entries[n] for n in self.names() if n not in self.collisions]
        out: list[Entry] = []
        for raw in spec.split(","):
            if raw.strip():
                entry = self.get(raw.strip())
                if entry not in out:
                    out.append(entry)
        if not out:
            raise HmbenchError(f"no {self.kind} named in {spec!r}", hint=f"valid: all, {', '.join(self.names())}")
        return out
