"""The plugin contract: entry points, registration, collisions, broken plugins, allow-list."""

import subprocess
import sys
import types

import pytest

import hmbench
from hmbench import hookspecs, plugins
from hmbench.errors import HmbenchError
from tests.fakes import Oracle


def _plugin(name, **hooks):
    """A throw-away plugin module with the given hook functions."""
    module = types.ModuleType(name)
    for hook_name, fn in hooks.items():
        setattr(module, hook_name, hmbench.hookimpl(fn))
    return module


@pytest.fixture
def registered():
    """Register throw-away plugins for one test and unregister them afterwards."""
    names = []

    def add(module, distribution=None):
        plugins.register_plugin(module, module.__name__, distribution)
        names.append(module.__name__)

    yield add
    for name in names:
        plugins.unregister_plugin(name)


def test_builtins_come_through_the_public_entry_point_group():
    infos = {i.name: i for i in plugins.plugin_infos()}
    assert infos["builtin_estimators"].distribution == "hmbench"
    assert infos["builtin_datasets"].distribution == "hmbench"
    estimators = plugins.estimator_registry()
    assert {"zero", "linreg", "homography"} <= set(estimators.names())
    assert estimators.get("zero").plugin == "hmbench"
    assert "synthetic" in plugins.dataset_registry().names()


def test_a_registered_plugin_appears_and_disappears(registered):
    registered(_plugin("oracle_plugin", register_estimators=lambda register: register(Oracle, aliases=("peek",))))
    registry = plugins.estimator_registry()
    assert registry.get("oracle").load() is Oracle
    assert registry.get("peek").name == "oracle"
    plugins.unregister_plugin("oracle_plugin")
    assert "oracle" not in plugins.estimator_registry().names()


def test_same_name_from_two_plugins_names_both_distributions(registered):
    registered(_plugin("first_plugin", register_estimators=lambda register: register(Oracle)), "dist-one")
    registered(_plugin("second_plugin", register_estimators=lambda register: register(Oracle)), "dist-two")
    registry = plugins.estimator_registry()
    with pytest.raises(HmbenchError, match="dist-one.*dist-two"):
        registry.get("oracle")
    assert "oracle" not in [e.name for e in registry.select("all")]


def test_a_misspelt_hook_fails_loudly_and_spares_the_others(registered):
    registered(_plugin("typo_plugin", register_estimator=lambda register: register(Oracle)))
    info = {i.name: i for i in plugins.plugin_infos()}["typo_plugin"]
    assert info.error and "register_estimator" in info.error
    assert "zero" in plugins.estimator_registry().names()


def test_a_plugin_whose_hook_raises_is_recorded_and_spares_the_others(registered):
    def boom(register):
        raise RuntimeError("no luck")

    registered(_plugin("boom_plugin", register_estimators=boom))
    assert "zero" in plugins.estimator_registry().names()
    info = {i.name: i for i in plugins.plugin_infos()}["boom_plugin"]
    assert "no luck" in info.error


def test_lazy_targets_are_imported_only_when_used(registered):
    registered(_plugin("lazy_plugin", register_estimators=lambda register: register(
        "tests.lazy_target_module:Lazy", name="lazy", needs={"camera"})))
    sys.modules.pop("tests.lazy_target_module", None)
    entry = plugins.estimator_registry().get("lazy")
    assert entry.needs == {"camera"}
    assert "tests.lazy_target_module" not in sys.modules
    assert entry.load().name == "lazy"


def test_a_lazy_target_that_fails_to_import_names_its_plugin(registered):
    registered(_plugin("missing_plugin", register_estimators=lambda register: register(
        "no_such_module_xyz:Thing", name="ghost")), "ghost-dist")
    with pytest.raises(HmbenchError, match="ghost-dist"):
        plugins.estimator_registry().get("ghost").load()


def test_a_string_target_needs_a_name(registered):
    registered(_plugin("nameless_plugin", register_estimators=lambda register: register("a.b:C")))
    plugins.estimator_registry()
    info = {i.name: i for i in plugins.plugin_infos()}["nameless_plugin"]
    assert "without a name" in info.error


def test_unknown_names_suggest_the_closest():
    with pytest.raises(HmbenchError) as excinfo:
        plugins.estimator_registry().get("linerg")
    assert "did you mean 'linreg'" in excinfo.value.hint
    assert "homography" in excinfo.value.hint


def test_every_hookspec_is_documented_and_tested():
    # datasette's habit: a hook without documentation or a test fails here.
    test_sources = "".join(p.read_text() for p in __import__("pathlib").Path(__file__).parent.glob("test_*.py"))
    hook_names = [name for name, caller in vars(plugins.pm.hook).items()  # every spec; none listed by hand
                  if not name.startswith("_") and caller.has_spec()]
    assert {"register_estimators", "register_run_options"} <= set(hook_names)
    for name in hook_names:
        spec = getattr(hookspecs, name)
        assert spec.__doc__ and "Args:" in spec.__doc__, name
        assert f"{name}=" in test_sources, f"hook {name} has no test"


def test_listing_does_not_import_torch():
    code = ("import sys\nfrom click.testing import CliRunner\nfrom hmbench.cli import main\n"
            "r = CliRunner().invoke(main, ['list'])\nassert r.exit_code == 0, r.output\n"
            "assert 'torch' not in sys.modules, 'hmbench list imported torch'\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_register_datasets_hook(registered):
    from tests.fakes import TinyDataset

    registered(_plugin("tiny_plugin", register_datasets=lambda register: register(TinyDataset)))
    assert plugins.dataset_registry().get("tiny").load() is TinyDataset


def test_register_commands_hook_adds_a_subcommand(registered):
    import click
    from click.testing import CliRunner

    from hmbench.cli import main

    @click.command("hello-plugin")
    def hello():
        click.echo("hello from a plugin")

    registered(_plugin("command_plugin", register_commands=lambda cli: cli.add_command(hello)))
    plugins.add_plugin_commands(main)
    try:
        assert CliRunner().invoke(main, ["hello-plugin"]).output.strip() == "hello from a plugin"
    finally:
        main.commands.pop("hello-plugin", None)


def test_register_run_options_hook_reaches_the_estimators_that_name_the_keyword(registered):
    from hmbench.engine import options
    from hmbench.registry import Entry

    class TakesDepth(Oracle):
        name = "takes-depth"

        def __init__(self, depth_m=1.0):
            super().__init__(depth_m=depth_m)

    registered(_plugin("depth_plugin", register_run_options=lambda register: register(
        "--depth-m", "depth_m", "scene depth, metres", metavar="M")), "depth-dist")
    found = {o.flag: o for o in plugins.run_options(reserved=("--seed",))}
    assert found["--depth-m"].keyword == "depth_m" and found["--depth-m"].plugin == "depth-dist"
    assert "--flownet-weights" in found  # the built-in FlowNet estimators register theirs the same way
    given = options.from_command_line([Entry("takes-depth", "estimator", TakesDepth, "p"),
                                       Entry("oracle", "estimator", Oracle, "p")],
                                      seed=0, shared={"depth_m": 2.5, "flownet_weights": None})
    assert options.construct_estimator(Entry("takes-depth", "estimator", TakesDepth, "p"), given).config == \
        {"depth_m": 2.5}
    assert options.construct_estimator(Entry("oracle", "estimator", Oracle, "p"), given).config == {}


def test_a_run_option_that_takes_a_flag_of_hmbench_is_left_out_with_the_plugins_error(registered):
    registered(_plugin("greedy_plugin", register_run_options=lambda register: register(
        "--seed", "seed", "another seed")), "greedy-dist")
    assert "--seed" not in {o.flag for o in plugins.run_options(reserved=("--seed",))}
    info = next(i for i in plugins.plugin_infos() if i.name == "greedy_plugin")
    assert "register_run_options" in info.error and "--seed" in info.error


def test_hmbench_run_and_train_offer_the_plugins_run_options():
    from click.testing import CliRunner

    from hmbench.cli import main

    for command in ("run", "train"):
        assert "--flownet-weights" in CliRunner().invoke(main, [command, "--help"]).output
