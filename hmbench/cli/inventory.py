"""``hmbench list`` and ``hmbench plugins``: what is installed, and what failed to load."""

from __future__ import annotations

from typing import Any

import click

from hmbench.cli.output import err, print_rows


@click.command("list")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def list_(as_json: bool) -> None:
    """List the registered estimators and datasets with their plugin and needs.

    \b
    Examples:
      hmbench list
      hmbench list --json | jq '.[] | select(.kind == "estimator") | .name'
    """
    from hmbench import plugins

    rows = []
    for kind, registry in (("estimator", plugins.estimator_registry()), ("dataset", plugins.dataset_registry())):
        for name in registry.names():
            entry = registry.entries[name]
            needs = entry.needs if kind == "estimator" else frozenset()
            rows.append({"kind": kind, "name": name, "aliases": list(entry.aliases), "plugin": entry.plugin,
                         "needs": None if needs is None else sorted(needs), "summary": entry.summary,
                         "conflict": registry.collisions.get(name)})
    def cells(r: dict[str, Any]) -> list[str]:
        needs = "?" if r["needs"] is None else (", ".join(r["needs"]) or "-")
        name = r["name"] + (f" ({', '.join(r['aliases'])})" if r["aliases"] else "")
        if r["conflict"]:
            name += f" [red]conflict: {', '.join(r['conflict'])}[/]"
        return [r["kind"], name, r["plugin"], needs, r["summary"]]

    print_rows(rows, as_json, "hmbench estimators and datasets", ("kind", "name", "plugin", "needs", "summary"), cells)
    _warn_broken_plugins()


def _warn_broken_plugins() -> None:
    from hmbench import plugins

    for info in plugins.plugin_infos():
        if info.error:
            fix = f"; {info.fix}" if info.fix else ""
            err.print(f"[yellow]warning:[/] plugin {info.name} ({info.distribution}) failed: {info.error}{fix}",
                      highlight=False, soft_wrap=True)
        elif info.warning:
            err.print(f"[yellow]warning:[/] plugin {info.name} ({info.distribution}): {info.warning}",
                      highlight=False, soft_wrap=True)


@click.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def plugins_(as_json: bool) -> None:
    """List the installed plugins, with the error of any that failed to load.

    \b
    Example:
      hmbench plugins
    """
    from hmbench import plugins

    infos = plugins.plugin_infos()
    # Building the registries runs each plugin's hooks, which records hook errors too.
    plugins.estimator_registry()
    plugins.dataset_registry()
    rows = [{"name": i.name, "distribution": i.distribution, "module": i.module, "hooks": list(i.hooks),
             "builtin": i.builtin, "error": i.error, "fix": i.fix, "warning": i.warning} for i in infos]
    def cells(r: dict[str, Any]) -> list[str]:
        if r["error"]:
            status = f"[red]failed: {r['error']}[/]" + (f" ({r['fix']})" if r["fix"] else "")
        elif r["warning"]:
            status = f"[yellow]loaded, but {r['warning']}[/]"
        else:
            status = "[green]loaded[/]"
        return [r["name"], r["distribution"], r["module"], ", ".join(r["hooks"]), status]

    print_rows(rows, as_json, "hmbench plugins", ("name", "distribution", "module", "hooks", "status"), cells)
    _warn_broken_plugins()
