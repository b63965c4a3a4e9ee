"""Bad input found at load, before any FMU runs (orchestrator/spec/, orchestrator/bind.py): each is
one line naming the value, the limit and the fix, exit code 2, and nothing is written."""
from __future__ import annotations

from pathlib import Path

import pytest
from test_orchestrator_scenario import write

from orchestrator import cli
from orchestrator.errors import ScenarioError
from orchestrator.fmi.values import of_type
from orchestrator.bind import check_scenario
from orchestrator.spec.scenario import load_scenario, parse_scenario

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"


def one_line_error(capsys, argv: list[str], message: str) -> None:
    """`usv-cosim ARGV` exits 2 with one line on stderr that contains `message`."""
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err and "Traceback" not in err, err
    assert err.count("\n") == 1, err


def renamed(path: Path, name: str) -> Path:
    path.write_text(path.read_text().replace('name = "toy"', f"name = {name}", 1))
    return path


@pytest.mark.parametrize("name", ['"../escape"', '"/tmp/abs"', '"a/b"', '".."', '""', '"a\\\\b"'],
                         ids=["parent", "absolute", "separator", "dotdot", "empty", "backslash"])
def test_scenario_name_must_be_a_plain_name(tmp_path, test_fmus, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    scenario = renamed(write(tmp_path, test_fmus), name)
    one_line_error(capsys, ["run", str(scenario)], "is not a plain name: it names a results folder")
    assert not (tmp_path / "results").exists() and not (tmp_path.parent / "escape").exists()


def test_variant_name_must_be_a_plain_name(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus)
    scenario.write_text(scenario.read_text() + '[variants."../up"]\ncontroller.gain = 1.0\n')
    one_line_error(capsys, ["compare", str(scenario), "--out", str(tmp_path / "o")],
                   "variant name '../up' is not a plain name")
    assert not (tmp_path / "o").exists() and not (tmp_path / "up").exists()


@pytest.mark.parametrize("value", ["bestt", "6", "true"])
def test_a_choice_that_is_no_item_is_refused_listing_the_items(tmp_path, capsys, value):
    one_line_error(capsys, ["run", str(CASE1), "--set", f"controller.method={value}", "--out", str(tmp_path / "o")],
                   "is not an item of the FMU's Enumeration: give one of 'proposed' (1), 'method_I' (2), "
                   "'method_II' (3), 'method_III' (4), 'best' (5)")
    assert not (tmp_path / "o").exists()


def test_a_choice_is_given_by_its_items_name_or_value():
    items = {"line": 1, "sine": 2, "waypoints": 3}
    assert of_type("Enumeration", "sine", "p", items=items) == 2
    assert of_type("Enumeration", 3, "p", items=items) == 3
    with pytest.raises(ScenarioError, match=r"p = True is not an item"):
        of_type("Enumeration", True, "p", items=items)  # a bool is no item's value


def test_integers_beyond_32_bits_are_refused_naming_the_parameter_and_range(tmp_path, capsys):
    one_line_error(capsys, ["run", str(CASE1), "--set", "controller.Np=4294967306", "--out", str(tmp_path / "o")],
                   "controller.Np = 4294967306 is out of range: FMI Integer values are 32-bit integers, "
                   "from -2147483648 to 2147483647")
    assert not (tmp_path / "o").exists()
    assert of_type("Integer", 2**31 - 1, "p") == 2**31 - 1
    assert of_type("Integer", -2**31, "p") == -2**31
    with pytest.raises(ScenarioError, match="out of range"):
        of_type("Enumeration", -2**31 - 1, "p")


@pytest.mark.parametrize("fields, message", [
    (dict(stop="inf"), "stop_time = inf is not a finite time"),
    (dict(stop="1e308"), "the run would take inf steps ((stop_time - start_time) / step_size = 1e+308 s / 0.1 s); "
                         "the limit is 10,000,000 steps: use a larger step_size or a shorter run"),
    (dict(stop=2.0, step="1e-300"), "the run would take 2e+300 steps"),
    (dict(stop=2.0, step="1e-7"), "the run would take 2e+07 steps"),
    (dict(stop="nan"), "stop_time = nan is not a finite time"),
])
def test_times_beyond_any_meant_run_are_refused(tmp_path, test_fmus, capsys, fields, message):
    one_line_error(capsys, ["run", str(write(tmp_path, test_fmus, **fields)), "--out", str(tmp_path / "o")], message)


@pytest.mark.parametrize("value, message", [
    ("nan", "t_settle = nan is not a finite time"),
    ("1.0", "t_settle = 1 s is not before stop_time = 1 s, so the metrics window [t_settle, stop_time] is empty"),
    ("5.0", "t_settle = 5 s is not before stop_time = 1 s"),
])
def test_t_settle_must_open_a_window_in_the_run(tmp_path, test_fmus, capsys, value, message):
    scenario = write(tmp_path, test_fmus)
    scenario.write_text(scenario.read_text().replace("step_size = 0.1", f"step_size = 0.1\nt_settle = {value}"))
    one_line_error(capsys, ["run", str(scenario), "--out", str(tmp_path / "o")], message)
    one_line_error(capsys, ["run", str(CASE1), "--set", f"t_settle={value}", "--set", "stop_time=1.0"], message)


def test_default_t_settle_of_a_short_run_is_its_start(tmp_path, test_fmus):
    assert load_scenario(write(tmp_path, test_fmus, stop=1.0)).experiment.t_settle == 0.0
    assert load_scenario(write(tmp_path, test_fmus, stop=30.0)).experiment.t_settle == 20.0


def test_link_delay_longer_than_the_run_is_refused(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus, top='[[links]]\nto = "controller.x"\ndelay = 1e308\n')
    one_line_error(capsys, ["run", str(scenario)], "link into controller.x: delay 1e+308 s + jitter 0 s is not "
                                                   "shorter than the run (1 s), so no sample would ever arrive")
    scenario = write(tmp_path, test_fmus, top='[[links]]\nto = "controller.x"\ndelay = 0.5\n')
    one_line_error(capsys, ["run", str(scenario), "--set", "stop_time=0.5"], "delay 0.5 s + jitter 0 s is not shorter")


def test_value_for_a_connected_input_is_refused_naming_both(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus, ctrl_params="x = 3.0")
    one_line_error(capsys, ["run", str(scenario), "--out", str(tmp_path / "o")],
                   "parameter controller.x is given a value, but it is the input of connection plant.x -> controller.x, "
                   "which overwrites it every step: remove the parameter (or the connection)")


def test_unreadable_scenario_files_are_named(tmp_path, capsys):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"name = \"x\"\n\xff\xfe\x00garbage")
    one_line_error(capsys, ["run", str(binary)], f"scenario '{binary}' is not UTF-8 text (byte 0xff at position 11)")
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    one_line_error(capsys, ["run", str(deep)], f"scenario '{deep}' nests arrays or tables too deeply")
    one_line_error(capsys, ["run", "/dev/null"], "scenario file '/dev/null' is not a regular file (a device, pipe "
                                                 "or socket): give the path of a .toml scenario file")
    sweep = tmp_path / "sweep.toml"
    sweep.write_bytes(b"\x80\x81")
    one_line_error(capsys, ["sweep", str(sweep)], f"{sweep} is not UTF-8 text (byte 0x80 at position 0)")


@pytest.mark.parametrize("text, message", [
    ("seed = -1\n[[axis]]\nparameter = \"plant.y0\"\nuniform = [0.0, 1.0]\n",
     "'seed' must be an integer >= 0 (numpy seeds are non-negative), got -1: give e.g. seed = 1"),
    ("[[axis]]\nparameter = \"plant.y0\"\nuniform = [0, inf]\n", "uniform = [0, inf]: give two finite numbers"),
    ("[[axis]]\nparameter = \"plant.y0\"\nuniform = [-1e308, 1e308]\n", "give two finite numbers (whose difference"),
    ("[[axis]]\nparameter = \"plant.y0\"\nnormal = [nan, 1.0]\n", "normal = [nan, 1.0]: give two finite numbers"),
    ("samples = 100000000\n[[axis]]\nparameter = \"plant.y0\"\nuniform = [0.0, 1.0]\n",
     "the sweep has 100,000,000 cases (grid points x samples); the limit is 100,000"),
    ("[[axis]]\nparameter = \"plant.y0\"\nvalues = [" + ", ".join(map(str, range(400))) + "]\n"
     "[[axis]]\nparameter = \"plant.x0\"\nvalues = [" + ", ".join(map(str, range(400))) + "]\n",
     "the sweep has 160,000 cases"),
], ids=["seed", "uniform-inf", "uniform-range", "normal-nan", "samples", "grid"])
def test_sweep_values_beyond_any_meant_sweep_are_refused(tmp_path, capsys, text, message):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'scenario = "{CASE1.as_posix()}"\n' + text)
    one_line_error(capsys, ["sweep", str(sweep), "--out", str(tmp_path / "o")], message)
    assert not (tmp_path / "o").exists()


def echo_chain(test_fmus, source: str) -> dict:
    """A scenario table: `source` (an output of Counter or IntegerEcho "first") into IntegerEcho's Integer input n."""
    return {"name": "types", "connections": [{"from": source, "to": "second.n"}],
            "fmus": [{"name": "counter", "fmu": str(test_fmus["Counter"])},
                     {"name": "first", "fmu": str(test_fmus["IntegerEcho"]), "parameters": {"n": 3}},
                     {"name": "second", "fmu": str(test_fmus["IntegerEcho"])}]}


def test_a_real_output_into_an_integer_input_is_refused_naming_connection_and_types(tmp_path, test_fmus, capsys):
    with pytest.raises(ScenarioError) as info:
        check_scenario(parse_scenario(echo_chain(test_fmus, "counter.count")))
    assert str(info.value).startswith("connection counter.count -> second.n: the output is Real and the input "
                                      "Integer, and FMI and SSP define no Real-to-Integer conversion"), info.value
    check_scenario(parse_scenario(echo_chain(test_fmus, "first.n_out")))  # Integer into Integer: fine
    path = tmp_path / "types.toml"
    path.write_text('name = "types"\nconnections = [{from = "counter.count", to = "second.n"}]\n' + "".join(
        f'[[fmus]]\nname = "{name}"\nfmu = "{test_fmus[model].as_posix()}"\n'
        for name, model in (("counter", "Counter"), ("first", "IntegerEcho"), ("second", "IntegerEcho"))))
    one_line_error(capsys, ["run", str(path), "--out", str(tmp_path / "o")], "no Real-to-Integer conversion")
    assert not (tmp_path / "o").exists()
