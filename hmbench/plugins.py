"""The pluggy manager: entry-point discovery, the allow-list, and plugins kept with their error."""

from __future__ import annotations

import difflib
import importlib.metadata
import os
from collections.abc import Callable, Collection
from dataclasses import dataclass

import pluggy

from hmbench import hookspecs
from hmbench.registry import Registry

ENTRY_POINT_GROUP = "hmbench"
BUILTIN_DISTRIBUTION = "hmbench"
ALLOW_ENV = "HMBENCH_LOAD_PLUGINS"


@dataclass
class PluginInfo:
    """One plugin as ``hmbench plugins`` shows it.

    ``name`` is the entry point (or the name given to ``pm.register``), ``distribution``
    the installed package that provides it, ``error`` why it failed to load (None if it
    loaded) and ``fix`` what to do about it; ``warning`` says why a plugin that loaded
    does nothing (no ``@hmbench.hookimpl`` implementation).
    """

    name: str
    distribution: str
    module: str
    hooks: tuple[str, ...] = ()
    error: str | None = None
    fix: str | None = None
    warning: str | None = None

    def failure(self) -> str:
        """One line for a user who names what this plugin should have registered."""
        return f"plugin {self.name} ({self.distribution}) failed to load: {self.error}"

    @property
    def builtin(self) -> bool:
        return self.distribution == BUILTIN_DISTRIBUTION


pm = pluggy.PluginManager(hookspecs.PROJECT)
pm.add_hookspecs(hookspecs)
_infos: dict[str, PluginInfo] = {}
_entry_points_loaded = False


def _allowed(distribution: str) -> bool:
    allow = os.environ.get(ALLOW_ENV)
    if allow is None or distribution == BUILTIN_DISTRIBUTION:
        return True
    return distribution in {d.strip() for d in allow.split(",") if d.strip()}


def _register_checked(obj: object, name: str, info: PluginInfo) -> None:
    """Register one plugin; a misspelt or mistyped hook unregisters it and records why, and a
    plugin that implements no hook is recorded with a warning."""
    try:
        pm.register(obj, name=name)
        pm.check_pending()
    except Exception as exc:
        if pm.is_registered(obj):
            pm.unregister(obj)
        info.error, info.fix = f"{type(exc).__name__}: {exc}", _hook_fix(obj)
    else:
        info.hooks = tuple(sorted(h.name for h in pm.get_hookcallers(obj) or ()))
        if not info.hooks:
            info.warning = _no_hooks(obj)
    _infos[name] = info


def _spec_names() -> list[str]:
    return sorted(n for n, caller in vars(pm.hook).items() if not n.startswith("_") and caller.has_spec())


def _hook_fix(obj: object) -> str:
    """What to change in a plugin whose hooks do not match the contract (``hookspecs``)."""
    specs = _spec_names()
    for attr in dir(obj):
        if pm.parse_hookimpl_opts(obj, attr) is not None and attr not in specs:
            close = difflib.get_close_matches(attr, specs, n=1)
            return (f"rename its hook {attr} to " + (repr(close[0]) if close else f"one of {', '.join(specs)}")
                    + " (see hmbench.hookspecs)")
    return f"give each hook the parameters its spec names (see hmbench.hookspecs: {', '.join(specs)})"


def _no_hooks(obj: object) -> str:
    """The warning for a plugin that registered nothing: which functions lack the decorator."""
    bare = [attr for attr in _spec_names() if callable(getattr(obj, attr, None))]
    if bare:
        return (f"its {', '.join(bare)} {'is' if len(bare) == 1 else 'are'} not decorated with @hmbench.hookimpl, "
                "so it registers nothing")
    return "it has no @hmbench.hookimpl function (register_estimators, register_datasets, ...), so it registers nothing"


def _load_fix(exc: BaseException, info: PluginInfo) -> str:
    """What to do about a plugin whose module failed to import."""
    missing = getattr(exc, "name", None) if isinstance(exc, ModuleNotFoundError) else None
    if missing:
        return (f"install the module {missing!r} that it imports (pip install it, or reinstall "
                f"{info.distribution} with its dependencies); `hmbench plugins` then shows it loaded")
    return (f"fix the error in {info.module} (or reinstall {info.distribution}); "
            "`hmbench plugins` then shows it loaded")


def load_entry_points() -> None:
    """Import every plugin in the ``hmbench`` entry-point group, once per process."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        distribution = ep.dist.name if ep.dist is not None else "?"
        if not _allowed(distribution) or ep.name in _infos:
            continue
        info = PluginInfo(name=ep.name, distribution=distribution, module=ep.value)
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin is listed, never fatal
            info.error, info.fix = f"{type(exc).__name__}: {exc}", _load_fix(exc, info)
            _infos[ep.name] = info
            continue
        _register_checked(obj, ep.name, info)


def register_plugin(obj: object, name: str, distribution: str | None = None) -> None:
    """Register a plugin object directly (tests and notebooks); undo with ``unregister_plugin``."""
    _register_checked(obj, name, PluginInfo(name=name, distribution=distribution or name,
                                            module=getattr(obj, "__name__", type(obj).__name__)))


def unregister_plugin(name: str) -> None:
    obj = pm.get_plugin(name)
    if obj is not None:
        pm.unregister(obj)
    _infos.pop(name, None)


def plugin_infos() -> list[PluginInfo]:
    """Every plugin that was found, loaded or not, built-ins first."""
    load_entry_points()
    return sorted(_infos.values(), key=lambda i: (not i.builtin, i.name))


def _build(hook_name: str, kind: str) -> Registry:
    load_entry_points()
    registry = Registry(kind)
    hook = getattr(pm.hook, hook_name)
    # Call each implementation on its own so that one plugin raising cannot stop the
    # others, and so that every registration is attributed to its distribution.
    for impl in hook.get_hookimpls():  # registration order
        info = _infos.get(impl.plugin_name)
        distribution = info.distribution if info else impl.plugin_name
        try:
            impl.function(register=registry.register_callback(distribution))
        except Exception as exc:
            if info is not None:
                info.error = f"{hook_name} raised {type(exc).__name__}: {exc}"
                info.fix = f"fix {hook_name} in {info.module} (the error is its own)"
    # What a broken plugin would have registered is missing; an unknown name then says why.
    registry.unavailable = [(info.failure(), info.fix) for info in _infos.values() if info.error]
    return registry


def add_plugin_commands(cli: object) -> None:
    """Let each loaded plugin add its subcommands; a plugin that raises is recorded, not fatal."""
    load_entry_points()
    for impl in pm.hook.register_commands.get_hookimpls():
        try:
            impl.function(cli=cli)
        except Exception as exc:
            info = _infos.get(impl.plugin_name)
            if info is not None:
                info.error = f"register_commands raised {type(exc).__name__}: {exc}"


@dataclass(frozen=True)
class RunOption:
    """An option a plugin added to ``hmbench run`` and ``train`` (``hookspecs.register_run_options``)."""

    flag: str
    keyword: str
    help: str
    metavar: str
    path: bool
    plugin: str
    #: Changes only how estimators train (``hookspecs.RegisterRunOption``).
    training: bool = False


def run_options(reserved: Collection[str] = ()) -> list[RunOption]:
    """Every plugin's run options, in registration order; a malformed flag or one that clashes
    with ``reserved`` flags or an earlier plugin's is left out and recorded as the plugin's error."""
    load_entry_points()
    found: list[RunOption] = []
    for impl in pm.hook.register_run_options.get_hookimpls():
        info = _infos.get(impl.plugin_name)
        distribution = info.distribution if info else impl.plugin_name
        try:
            impl.function(register=_run_option_register(found, reserved, distribution))
        except Exception as exc:
            if info is not None:
                info.error = f"register_run_options raised {type(exc).__name__}: {exc}"
    return found


def _run_option_register(found: list[RunOption], reserved: Collection[str], distribution: str) -> Callable[..., None]:
    """The ``register`` callback one plugin's ``register_run_options`` gets (``hookspecs.RegisterRunOption``)."""
    def register(flag: str, keyword: str, help: str, *, metavar: str = "VALUE", path: bool = False,
                 training: bool = False) -> None:
        taken = set(reserved) | {o.flag for o in found}
        if not (flag.startswith("--") and len(flag) > 2) or flag in taken or not keyword.isidentifier():
            why = "is taken" if flag in taken else "is not --NAME with a keyword that is a Python name"
            raise ValueError(f"run option {flag!r} ({keyword!r}) {why}")
        found.append(RunOption(flag, keyword, help, metavar, path, distribution, training))
    return register


def estimator_registry() -> Registry:
    """All estimators registered by the loaded plugins (built fresh on each call)."""
    return _build("register_estimators", "estimator")


def dataset_registry() -> Registry:
    """All datasets registered by the loaded plugins (built fresh on each call)."""
    return _build("register_datasets", "dataset")
