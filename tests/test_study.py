"""Study files: the bundled studies parse; every kind of bad input is refused naming the key
and the value."""

from __future__ import annotations

from pathlib import Path

import pytest

from optdisc.design import DEFAULT_SOLVER
from optdisc.errors import ConfigError
from optdisc.study.spec import DesignSpec, load_study, parse_study

STUDIES = Path(__file__).resolve().parent.parent / "studies"

MINIMAL = """
name = "s"
[model]
ref = "spring_mass"
[design]
rates = [10, 20]
"""


def test_bundled_studies_parse():
    files = sorted(STUDIES.glob("*.toml"))
    assert {f.stem for f in files} >= {"rotor", "pendulum", "two_mass", "spring_mass"}
    for f in files:
        s = load_study(f)
        assert s.design.rates and s.model.ref
        s.make_environment()


def test_rotor_study_is_the_papers():
    s = load_study(STUDIES / "rotor.toml")
    assert s.design.rates == (18, 20, 22, 25, 28, 30, 32, 35, 40, 45, 50, 60)
    assert s.design.formulas == ("one-step", "two-step")
    assert s.design.solvers == ("paper", "ipopt", "ipopt-reduced")
    assert s.design.compare == ("euler", "ab2")


def test_minimal_defaults():
    s = parse_study(MINIMAL)
    assert s.design.formulas == ("one-step", "two-step")
    assert s.design.solvers == (DEFAULT_SOLVER,) == ("ipopt-reduced",)
    assert s.design.compare == ()
    assert s.scenario.rates == ()
    assert s.make_environment().alpha == 1.0


def test_not_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = 'x'\n[model\nref = 'rotor'\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: not a valid TOML file"):
        load_study(p)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_study(tmp_path / "nope.toml")


@pytest.mark.parametrize("text,pattern", [
    # misspelt top-level key, design key, environment key and scenario key: named, closest
    # known key suggested
    (MINIMAL + "solvres = ['paper']\n", None),  # TOML: after [design] -> design.solvres
    ("nmae = 's'\n" + MINIMAL.replace('name = "s"', ""),
     r"top level: unknown key 'nmae' \(did you mean 'name'\?\)"),
    (MINIMAL.replace("rates = [10, 20]", "rate = [10, 20]"),
     r"\[design\]: unknown key 'rate' \(did you mean 'rates'\?\)"),
    (MINIMAL + "[environment]\nalpah = 0.5\n",
     r"\[environment\]: unknown key 'alpah' \(did you mean 'alpha'\?\)"),
    (MINIMAL + "[scenario]\nduraton = 3.0\n",
     r"\[scenario\]: unknown key 'duraton' \(did you mean 'duration'\?\)"),
    (MINIMAL.replace('ref = "spring_mass"', 'ref = "spring_mass"\nparams = {}'),
     r"\[model\]: unknown key 'params' \(did you mean 'parameters'\?\)"),
])
def test_unknown_keys_named_with_suggestion(text, pattern):
    if pattern is None:
        pattern = r"\[design\]: unknown key 'solvres' \(did you mean 'solvers'\?\)"
    with pytest.raises(ConfigError, match=pattern):
        parse_study(text, source="s.toml")


@pytest.mark.parametrize("old,new,pattern", [
    ("rates = [10, 20]", 'rates = "10, 20"', r"design\.rates must be a list, got '10, 20' \(str\)"),
    ("rates = [10, 20]", 'rates = [10, "x"]', r"design\.rates\[1\] must be a number, got 'x'"),
    ("rates = [10, 20]", "rates = [10, -5]", r"design\.rates\[1\] must be positive, got -5"),
    ("rates = [10, 20]", "rates = [10, 10]", r"design\.rates lists \[10\.0\] more than once"),
    ('ref = "spring_mass"', "ref = 3", r"model\.ref must be a string, got 3 \(int\)"),
    ('name = "s"', "name = true", r"name must be a string, got True \(bool\)"),
    ("rates = [10, 20]", "rates = [10]\nsolvers = 'paper'",
     r"design\.solvers must be a list, got 'paper' \(str\)"),
    ("rates = [10, 20]", "rates = [10]\nsolvers = ['ipop']",
     r"design\.solvers\[0\]: unknown name 'ipop' \(did you mean 'ipopt'\?\)"),
    ("rates = [10, 20]", "rates = [10]\ncompare = ['ab9']",
     r"design\.compare\[0\]: unknown name 'ab9' \(did you mean 'ab\d'\?\)"),
    ("rates = [10, 20]", "rates = [10]\nformulas = ['two_step']",
     r"design\.formulas\[0\]: unknown name 'two_step' \(did you mean 'two-step'\?\)"),
])
def test_wrong_types_and_values_named(old, new, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_study(MINIMAL.replace(old, new), source="s.toml")


def test_environment_value_checked_by_environment():
    with pytest.raises(ConfigError, match=r"\[environment\].*alpha must be in \[0, 1\], got 2"):
        parse_study(MINIMAL + "[environment]\nalpha = 2.0\n", source="s.toml")
    with pytest.raises(ConfigError, match=r"environment\.prefilter_order must be an integer, "
                                          r"got 2\.5"):
        parse_study(MINIMAL + "[environment]\nprefilter_order = 2.5\n", source="s.toml")
    with pytest.raises(ConfigError, match=r"environment\.alpha must be a number, got 'high'"):
        parse_study(MINIMAL + "[environment]\nalpha = 'high'\n", source="s.toml")


def test_missing_model():
    with pytest.raises(ConfigError, match=r"s\.toml: \[model\]: missing"):
        parse_study('name = "s"\n[design]\nrates = [10]\n', source="s.toml")
    with pytest.raises(ConfigError, match=r"model\.ref: missing"):
        parse_study('name = "s"\n[model]\n[design]\nrates = [10]\n', source="s.toml")
    with pytest.raises(ConfigError, match=r"model\.ref is empty"):
        parse_study('name = "s"\n[model]\nref = " "\n[design]\nrates = [10]\n', source="s.toml")


def test_empty_rate_list():
    with pytest.raises(ConfigError, match=r"s\.toml: design\.rates is empty"):
        parse_study(MINIMAL.replace("rates = [10, 20]", "rates = []"), source="s.toml")
    with pytest.raises(ConfigError, match=r"design\.rates: missing"):
        parse_study(MINIMAL.replace("rates = [10, 20]", ""), source="s.toml")


def test_scenario_checks():
    with pytest.raises(ConfigError, match=r"scenario\.step: missing"):
        parse_study(MINIMAL + "[scenario]\nrates = [10]\n")
    with pytest.raises(ConfigError, match=r"scenario\.step_time \(3\.0\) must be before"):
        parse_study(MINIMAL + "[scenario]\nrates = [10]\nstep = 0.1\nstep_time = 3.0\n"
                    "duration = 2.0\n")
    with pytest.raises(ConfigError, match=r"scenario\.step\.u must be a number, got 'big'"):
        parse_study(MINIMAL + "[scenario]\nrates = [10]\nstep = { u = 'big' }\n")


def test_nothing_to_do():
    with pytest.raises(ConfigError, match="nothing to do"):
        parse_study(MINIMAL.replace("rates = [10, 20]", "rates = [10]\nformulas = []"))


def test_relative_model_path_resolved_against_study(tmp_path):
    (tmp_path / "my_plant.py").write_text("def make_plant():\n    pass\n")
    p = tmp_path / "study.toml"
    p.write_text(MINIMAL.replace('ref = "spring_mass"', 'ref = "my_plant.py"'))
    s = load_study(p)
    assert s.model.ref == str(tmp_path / "my_plant.py")


def test_identity_depends_on_name_and_model_only():
    a = parse_study(MINIMAL)
    b = parse_study(MINIMAL.replace("rates = [10, 20]", "rates = [10, 20, 30]"))
    c = parse_study(MINIMAL.replace('name = "s"', 'name = "t"'))
    assert a.identity == b.identity != c.identity


@pytest.mark.parametrize("table,pattern", [
    ("[design.options.paper]\nmax_iter = 'abc'",
     r"s\.toml: design\.options\.paper\.max_iter must be an integer, got 'abc' \(str\)"),
    ("[design.options.paper]\nmax_iter = 2.5",
     r"design\.options\.paper\.max_iter must be an integer, got 2\.5 \(float\)"),
    ("[design.options.paper]\nmax_iter = -5", r"design\.options\.paper\.max_iter must be >= 1"),
    ("[design.options.paper]\nmax_iter = 0", r"design\.options\.paper\.max_iter must be >= 1"),
    ("[design.options.paper]\nrtol = 'tight'",
     r"design\.options\.paper\.rtol must be a number, got 'tight'"),
    ("[design.options.paper]\nauto_start = 'yes'",
     r"design\.options\.paper\.auto_start must be true or false, got 'yes' \(str\)"),
    ("[design.options.paper]\nmax_itr = 3",
     r"\[design\.options\.paper\]: unknown option 'max_itr' \(did you mean 'max_iter'\?\)"),
    ("[design.options.ipopt-reduced]\nhessian = 'exakt'",
     r"design\.options\.ipopt-reduced\.hessian must be one of 'auto', 'exact', "
     r"'limited-memory', got 'exakt' \(did you mean 'exact'\?\)"),
    ("[design.options.ipopt-reduced]\nbounds = [3, 0]",
     r"design\.options\.ipopt-reduced\.bounds must have lo < hi, got \[3, 0\]"),
    ("[design.options.ipopt-reduced]\nipopt = { tol = [1] }",
     r"design\.options\.ipopt-reduced\.ipopt\.tol must be a number, string or boolean"),
    ("[design.options.ipopt]\nmax_outer = true",
     r"design\.options\.ipopt\.max_outer must be an integer, got True \(bool\)"),
    ("[design.options.ipop]\nmax_iter = 3",
     r"\[design\.options\]: unknown solver 'ipop' \(did you mean 'ipopt'\?\)"),
])
def test_solver_option_values_checked_naming_the_key(table, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_study(MINIMAL + table + "\n", source="s.toml")


def test_valid_solver_options_kept_as_written():
    s = parse_study(MINIMAL + "[design.options.ipopt-reduced]\nmax_iter = 300\nbounds = [0, 3]\n"
                    "ipopt = { tol = 1e-8, mu_strategy = 'adaptive' }\n"
                    "[design.options.paper]\nrtol = 1e-12\nauto_start = true\n")
    assert s.design.options == {
        "ipopt-reduced": {"max_iter": 300, "bounds": [0, 3],
                          "ipopt": {"tol": 1e-8, "mu_strategy": "adaptive"}},
        "paper": {"rtol": 1e-12, "auto_start": True}}


def test_solver_options_checked_in_code_too():
    with pytest.raises(ConfigError, match=r"design\.options\.paper\.max_iter must be an integer"):
        DesignSpec(rates=(10.0,), options={"paper": {"max_iter": "abc"}})


def test_confirm_large():
    assert parse_study(MINIMAL).confirm_large is False
    assert parse_study("confirm_large = true\n" + MINIMAL).confirm_large is True
    with pytest.raises(ConfigError, match=r"confirm_large must be true or false, got 'yes'"):
        parse_study("confirm_large = 'yes'\n" + MINIMAL, source="s.toml")


@pytest.mark.parametrize("name", ["../../etc", "a/b", "..", ".hidden", "with space", "", "x" * 129,
                                  "tab\tname"])
def test_study_name_must_be_one_safe_path_component(name):
    text = MINIMAL.replace('name = "s"', f"name = {name!r}".replace("'", '"')
                           if "\t" not in name else 'name = "tab\\tname"')
    with pytest.raises(ConfigError, match=r"study\.toml: name: .* is not a valid study name"):
        parse_study(text, source="study.toml")


@pytest.mark.parametrize("name", ["rotor-paper", "spring_mass", "v1.2", "A"])
def test_valid_study_names(name):
    assert parse_study(MINIMAL.replace('"s"', f'"{name}"')).name == name


def test_cli_refuses_unsafe_name_before_writing(tmp_path, monkeypatch, capsys):
    from optdisc.cli import main

    (tmp_path / "work").mkdir()
    (tmp_path / "work" / "s.toml").write_text(MINIMAL.replace('"s"', '"../../etc"'))
    monkeypatch.chdir(tmp_path / "work")
    assert main(["run", "s.toml"]) == 2
    assert "is not a valid study name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["s.toml", "work"]


def test_scenario_rates_must_be_design_rates():
    text = MINIMAL + "[scenario]\nrates = [10, 25, 30]\nstep = 0.1\n"
    with pytest.raises(ConfigError, match=r"study\.toml: scenario\.rates: 25, 30 Hz are not "
                                          r"among design\.rates \(10, 20 Hz\)"):
        parse_study(text, source="study.toml")


def test_scenario_duration_beyond_the_frame_limit():
    text = MINIMAL + "[scenario]\nrates = [20]\nstep = 0.1\nduration = 1e9\n"
    with pytest.raises(ConfigError, match=r"scenario\.duration = 1e\+09 s at 20 Hz needs "
                                          r"20,000,000,000 frames, more than .* 100,000"):
        parse_study(text, source="study.toml")
    assert parse_study(text.replace("1e9", "5000")).scenario.duration == 5000


@pytest.mark.parametrize("line, pattern", [
    ('tol = "abc"', r"ipopt-reduced\.ipopt\.tol = 'abc': IPOPT's option 'tol' takes a number"),
    ("mu_strategy = 3",
     r"ipopt-reduced\.ipopt\.mu_strategy = 3: IPOPT's option 'mu_strategy' takes a string"),
    ("nonexistent_opt = 1",
     r"ipopt-reduced\.ipopt\.nonexistent_opt = 1: IPOPT has no option"),
])
def test_ipopt_option_types_checked_naming_the_key(line, pattern):
    text = (MINIMAL + 'solvers = ["ipopt-reduced"]\n[design.options.ipopt-reduced.ipopt]\n'
            + line + "\n")
    with pytest.raises(ConfigError, match=r"study\.toml: design\.options\." + pattern):
        parse_study(text, source="study.toml")


def test_valid_ipopt_options_pass():
    text = (MINIMAL + 'solvers = ["ipopt-reduced"]\n[design.options.ipopt-reduced.ipopt]\n'
            'tol = 1e-8\nmu_strategy = "adaptive"\nmax_cpu_time = 100\n')
    study = parse_study(text)
    assert study.design.options["ipopt-reduced"]["ipopt"]["mu_strategy"] == "adaptive"
