"""The plugin contract: the hooks an hmbench plugin may implement.

Hook implementations may accept fewer arguments than a spec names, so specs only ever
gain arguments at the end.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any
from typing import Protocol as TypingProtocol

import pluggy

PROJECT = "hmbench"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


class Register(TypingProtocol):
    """The callback a registration hook receives.

    ``register(target, name=None, *, aliases=(), needs=None, summary=None)``

    Args:
        target: an Estimator/Dataset subclass or factory, or a ``"module:attr"`` string
            that is imported only when the entry is first used (keeps ``hmbench list`` fast
            and free of heavy imports such as torch).
        name: registry name; required for a string target, else taken from ``target.name``.
        aliases: other names that resolve to this entry.
        needs: for a string target, what ``hmbench list`` shows as its needs without
            importing it (estimators only).
        summary: one line for ``hmbench list``; defaults to the target's docstring.
    """

    def __call__(self, target: Any, name: str | None = None, *, aliases: tuple[str, ...] = (),
                 needs: set[str] | None = None, summary: str | None = None) -> None: ...


@hookspec
def register_estimators(register: Register) -> None:
    """Register estimators by calling ``register(EstimatorClass)`` once per estimator.

    Args:
        register: see ``Register``. Names must be unique across all plugins; a clash
            is reported with both distributions' names.

    Returns:
        Nothing; return values are ignored.
    """


@hookspec
def register_datasets(register: Register) -> None:
    """Register dataset adapters by calling ``register(DatasetClass)`` once per dataset.

    Args:
        register: see ``Register``. The registered target is called with the text after
            the colon of ``--datasets NAME:ARG`` (or None) and must return a ``Dataset``.

    Returns:
        Nothing; return values are ignored.
    """


@hookspec
def register_commands(cli: Any) -> None:
    """Add subcommands to the ``hmbench`` command line.

    Args:
        cli: the top-level ``click.Group``; call ``cli.add_command(command)`` or decorate
            with ``@cli.command()``. Keep imports inside the command functions so that
            ``hmbench --help`` stays fast.

    Returns:
        Nothing; return values are ignored.
    """


class RegisterRunOption(TypingProtocol):
    """The callback ``register_run_options`` receives.

    ``register(flag, keyword, help, *, metavar="VALUE", path=False, training=False)``

    Args:
        flag: the option as users type it, e.g. ``"--flownet-weights"``; unique across
            plugins and hmbench's own options.
        keyword: the estimator keyword argument it sets, e.g. ``"flownet_weights"``.
        help: one line for ``--help``.
        metavar: how ``--help`` names the value.
        path: True when the value is a file that must exist (checked before anything runs).
        training: True when the option changes only how an estimator trains (a loss, a
            pretrained start): ``hmbench predict`` then accepts it only to find a training
            that ``hmbench train`` cached, and leaves it out of its ``--help``.
    """

    def __call__(self, flag: str, keyword: str, help: str, *, metavar: str = "VALUE",
                 path: bool = False, training: bool = False) -> None: ...


@hookspec
def register_run_options(register: RegisterRunOption) -> None:
    """Add options to ``hmbench run`` and ``hmbench train`` that reach a plugin's estimators.

    ``--flag VALUE`` passes ``keyword=VALUE`` to every selected estimator whose factory
    names ``keyword`` explicitly, as ``--seed`` and ``--profile`` do (see
    ``hmbench.options``); estimators that do not name it never see it. The core thus
    knows no plugin's options, and a plugin's option is one flag, not a
    ``--option NAME.KEY=VALUE`` per estimator.

    Args:
        register: see ``RegisterRunOption``. A flag that clashes with another is left out,
            and the plugin's error records why.

    Returns:
        Nothing; return values are ignored.
    """


Factory = Callable[..., Any]
