"""Scene parameters have declared types and limits, checked before ``build()`` with one line naming the
parameter (issue #24, items 14 and 15): ``run --set``, ``sweep --grid/--set`` and ``list --params``."""

from __future__ import annotations

import inspect

import pytest

from particleviz import cli, scenes
from particleviz.params import Interval, ParameterError, check_values, parameter_specs, scene_parameters


@pytest.mark.parametrize("scene", list(scenes.SCENES))
def test_every_built_in_parameter_is_typed_and_limited_and_its_defaults_pass(scene):
    module = scenes.load_scene(scene)
    specs = parameter_specs(module)
    defaults, takes_any = scene_parameters(module)
    assert not takes_any
    for name, spec in specs.items():
        assert spec.kind in (int, float, bool, str), f"{scene}.{name}: no checked type"
        if spec.kind is int or spec.kind is str:  # a count has a range; a text, its choices
            assert spec.interval is not None or spec.choices is not None, f"{scene}.{name}: no limits"
    check_values(module, scene, {n: d for n, d in defaults.items() if d is not inspect.Parameter.empty})
    for options in (getattr(module, "REVIEW", {}).get("options", {}), getattr(module, "ENERGY_QUICK", {})):
        check_values(module, scene, options)


# the values of the issue, each of which gave a traceback or a wrong error
BAD = [
    ("rope", "links=-3", "--set links=-3: scene rope's links: expected a value in [1, 10000], got -3"),
    ("rope", "links=2.5", "--set links=2.5: scene rope's links: expected an integer, got 2.5"),
    ("rope", "links=10**10", "--set links='10**10': scene rope's links: expected an integer, got the text "
                             "'10**10' (values are Python literals"),
    ("rope", "links=True", "--set links=True: scene rope's links: expected an integer, got True"),
    ("rope", f"links={10**400}", "--set links=1000000000000000000000000000000000000000000000000"),
    ("rope", f"ks={10**400}", "--set ks=1000000000000000000000000000000000000000000000000"),
    ("cloth", "n=0", "--set n=0: scene cloth's n: expected a value in [2, 500], got 0"),
    ("cloth", "n=100000", "--set n=100000: scene cloth's n: expected a value in [2, 500], got 100000"),
    ("chain", "length=1.5", "--set length=1.5: scene chain requires length > span (the chain must be longer "
                            "than the distance between its pins; span = 2.0, its default)"),
    ("pendulum", "length=1e999", "--set length=inf: scene pendulum's length: expected a finite number"),
    ("galaxy", "method='bh'", "--set method='bh': scene galaxy's method: expected one of 'direct', "
                              "'barnes_hut', 'auto', got 'bh'"),
]


@pytest.mark.parametrize("scene, item, message", BAD)
def test_a_bad_set_value_is_one_line_naming_the_parameter(tmp_path, capsys, scene, item, message):
    rrd = tmp_path / "x.rrd"
    assert cli.main(["run", scene, "--set", item, "--steps", "1", "--rrd", str(rrd), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"particleviz: error: {message}"), err
    assert not rrd.exists()


def test_a_condition_on_two_parameters_holds_when_both_are_set(tmp_path, capsys):
    rrd = tmp_path / "x.rrd"
    assert cli.main(["run", "chain", "--set", "span=0.5", "--set", "length=1.5", "--set", "links=4",
                     "--steps", "1", "--rrd", str(rrd), "--no-progress"]) == 0
    assert rrd.exists()


@pytest.mark.parametrize("args, message", [
    (["rope", "--grid", "links=4,-1"], "--grid links=-1: scene rope's links: expected a value in [1, 10000]"),
    (["rope", "--grid", "ks=1000", "--set", "links=0.5"], "--set links=0.5: scene rope's links: expected an "
                                                           "integer"),
    (["chain", "--grid", "length=2.5,1.5", "--grid", "span=1,2"],
     "--grid span=2 length=1.5: scene chain requires length > span"),
])
def test_a_bad_sweep_value_is_refused_before_anything_runs(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert cli.main(["sweep", *args, "--steps", "1", "--no-plot", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_list_params_shows_types_limits_and_conditions(capsys):
    assert cli.main(["list", "--params", "chain"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "links: int = 40, in [1, 10000]"
    assert out[-1] == "requires length > span (the chain must be longer than the distance between its pins)"
    assert cli.main(["list", "--params", "galaxy"]) == 0
    assert "method: str = 'direct', one of 'direct', 'barnes_hut', 'auto'" in capsys.readouterr().out


KWARGS = """
from particleviz.scenes import rope
DESCRIPTION = "takes anything"
def build(seed=0, dt=None, integrator=None, **params):
    return rope.build(seed, dt, integrator, links=3)
"""


def test_list_params_of_a_kwargs_scene_says_one_thing(tmp_path, capsys):
    scene = tmp_path / "anything.py"
    scene.write_text(KWARGS)
    assert cli.main(["list", "--params", str(scene)]) == 0
    captured = capsys.readouterr()
    # it said "**kwargs: build() also takes any other name" and then "has no parameters besides ..."
    assert captured.out == ("**kwargs: build() also takes any names besides seed, dt and integrator, "
                            "passed to it unchecked\n")
    assert captured.err == ""
    scene.write_text(KWARGS.replace("**params", "k: int = 1, **params"))
    assert cli.main(["list", "--params", str(scene)]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines() == ["k: int = 1", "**kwargs: build() also takes other names, passed to "
                                         "it unchecked"]
    assert captured.err == ""


USER = """
from typing import Optional
from particleviz.scenes import rope
DESCRIPTION = "typed without postponed annotations"
LIMITS = {"links": "(1, 8]"}
def build(seed=0, dt=None, integrator=None, links: int = 3, gain: Optional[float] = None,
          label: "str | None" = None, anything=0):
    return rope.build(seed, dt, integrator, links=links)
"""


def test_a_users_scene_is_checked_from_its_own_annotations(tmp_path, capsys):
    scene = tmp_path / "typed.py"
    scene.write_text(USER)
    module = scenes.load_scene(str(scene))
    specs = parameter_specs(module)
    assert (specs["links"].kind, specs["gain"].kind, specs["gain"].optional) == (int, float, True)
    assert (specs["label"].kind, specs["label"].optional, specs["anything"].kind) == (str, True, None)
    check_values(module, "typed", {"links": 8, "gain": None, "label": "x", "anything": [1, "z"]})
    for values, message in [({"links": 1}, "expected a value in (1, 8]"), ({"gain": "x"}, "expected a finite "
                            "number or None"), ({"label": 3}, "expected a text")]:
        with pytest.raises(ParameterError, match=message.replace("(", r"\(").replace("]", r"\]")):
            check_values(module, "typed", values)
    scene.write_text(USER.replace('"(1, 8]"', '"1 to 8"'))
    assert cli.main(["list", "--params", str(scene)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "LIMITS['links']: not an interval like '[1, 10]'" in err


def test_intervals_include_their_square_ends_only():
    closed, open_ = Interval.parse("[0, 1]"), Interval.parse("(0, inf)")
    assert 0 in closed and 1 in closed and 1.0000001 not in closed
    assert 0 not in open_ and 1e300 in open_ and float("inf") not in open_
    with pytest.raises(ValueError, match="empty interval"):
        Interval.parse("[2, 1]")
