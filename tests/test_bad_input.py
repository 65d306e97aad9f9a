"""Bad input never ends in a traceback: a scenario file or a ``--set`` text, mutated from
the shipped scenarios by hypothesis, either loads or stops with one line that says where
and what was expected (sewb_drake/scene/scenario.py, yaml_fields.not_a_document), and the
CLI exits 2 with that line."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sewb_drake.app.cli import main
from sewb_drake.errors import ScenarioError
from sewb_drake.scene.scenario import Scenario, load_scenario, project_root

SHIPPED = sorted((project_root() / "diagrams").glob("*.yaml"))
TEXTS = {p.name: p.read_text() for p in SHIPPED}

def _fuzz(examples: int):
    return settings(max_examples=examples, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])



# values a field may be handed: wrong types, huge and non-finite numbers, nesting
SCALARS = st.one_of(
    st.integers(min_value=-10**30, max_value=10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from([".nan", "-.inf", "1e999", "-1e-999", "null", "~", "true", "no", "''",
                     "[]", "{}", "!Nope {}", "!SimDriver {robot: ideal}", "0x1F", "1_000"]),
    st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12).map(repr))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"),
    st.dictionaries(st.sampled_from(["a", "x", "radius", "kind", "speed"]), inner,
                    max_size=3).map(lambda d: "{" + ", ".join(f"{k}: {v}" for k, v in d.items())
                                    + "}")), max_leaves=8)
_SCALAR_LINE = re.compile(r"^(\s*-?\s*[A-Za-z_][A-Za-z0-9_]*:\s)(\S.*)$", re.M)


def _check_message(error: ScenarioError) -> None:
    message = str(error)
    assert "\n" not in message and "expected" in message, message


def _load_text(text: str | bytes) -> Scenario | None:
    """load_scenario of the text written to a file: a Scenario, or None after a
    ScenarioError whose message is one line that says what was expected."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzzed.yaml"
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text)
        try:
            return load_scenario(path)
        except ScenarioError as e:
            _check_message(e)
            return None


@st.composite
def mutated(draw) -> str:
    """A shipped scenario's text, changed in one of the ways a hand or a tool mangles a
    file: cut off, bytes put in, a value replaced, an unknown key added, deep nesting."""
    text = TEXTS[draw(st.sampled_from(sorted(TEXTS)))]
    how = draw(st.sampled_from(["truncate", "insert", "replace", "unknown_key", "nest"]))
    if how == "truncate":
        return text[:draw(st.integers(0, len(text)))]
    if how == "insert":
        at = draw(st.integers(0, len(text)))
        junk = draw(st.text(min_size=1, max_size=20))
        return text[:at] + junk + text[at:]
    lines = list(_SCALAR_LINE.finditer(text))
    line = lines[draw(st.integers(0, len(lines) - 1))]
    if how == "replace":
        value = draw(VALUES)
    elif how == "unknown_key":
        value = line.group(2) + "\n" + " " * (len(line.group(1)) - len(line.group(1).lstrip())) \
            + draw(st.sampled_from(["nope", "radiuss", "controler", "x_rang"])) + ": 1"
    else:
        depth = draw(st.integers(10, 3000))
        value = "[" * depth + "1" + "]" * depth
    return text[:line.start(2)] + value + text[line.end(2):]


@_fuzz(1000)
@given(mutated())
def test_a_mutated_scenario_file_loads_or_stops_with_one_line(text):
    _load_text(text)


@_fuzz(300)
@given(st.binary(max_size=300))
def test_random_bytes_as_a_scenario_file_stop_with_one_line(data):
    _load_text(data)


@_fuzz(700)
@given(st.one_of(VALUES, st.text(max_size=40), mutated().map(lambda t: t[:200])))
def test_a_mutated_set_text_loads_or_stops_with_one_line(text):
    try:
        load_scenario(SHIPPED[0], overrides=text)
    except ScenarioError as e:
        _check_message(e)


@pytest.mark.parametrize("text, where", [
    ("name: [x\n", "fuzzed.yaml:2:1: not valid YAML"),
    ("", "fuzzed.yaml: empty, expected"),
    ("- 1\n- 2\n", "fuzzed.yaml: a list [1, 2], expected a YAML mapping"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "fuzzed.yaml: byte 0 is not UTF-8 text"),
    ("name: x\nnope: 1\n", "nope"),
    ("task: {targets: [[1, 0, 1]]}\ncontroller: {d_b: 1e999}\n", "controller.d_b"),
])
def test_each_kind_of_bad_file_names_where_and_what(text, where):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzzed.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(ScenarioError) as e:
            load_scenario(path)
    _check_message(e.value)
    assert where in str(e.value)


def test_the_cli_exits_2_with_one_line_and_no_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("task: {targets: [[1, 2, 3]\n")
    for argv in (["run", str(bad)], ["run", str(tmp_path)],
                 ["run", str(SHIPPED[0]), "--set", "controller: {d_b: ["],
                 ["bench", str(bad), "--trials", "1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("sewb: error: ") and err.count("\n") == 1, err
        assert "Traceback" not in err


@pytest.mark.parametrize("argv, named", [
    (["run", "--seed", "-3"], "sewb run: argument --seed: '-3'"),
    (["bogus"], "invalid choice: 'bogus'"),
    (["faults", "--jobs", "x"], "sewb faults: argument --jobs: 'x'"),
    (["bench", "--trials"], "argument --trials: expected one argument"),
    (["sweep", "--param", "d_b"], "the following arguments are required: --values"),
])
def test_a_bad_argument_is_one_line_not_the_usage(argv, named, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("sewb: error: ") and err.count("\n") == 1, err
    assert named in err and "usage:" not in err and "--help" in err


def _run_folder(folder: Path) -> Path:
    """A run folder as tests/test_plots.py makes it (Exp 1's scenario, a made-up log), with
    a metrics.json without threats."""
    from test_plots import make_run_folder

    make_run_folder(folder)
    (folder / "metrics.json").write_text('{"threats": []}')
    return folder


@_fuzz(60)
@given(st.sampled_from(["log.csv", "metrics.json", "scenario.yaml"]),
       st.sampled_from(["truncate", "insert", "bytes"]), st.data())
def test_a_mangled_run_folder_is_plotted_or_refused_with_one_line(name, how, data):
    """``sewb plot`` and ``sewb oracle`` on a run folder one of whose files is cut off, has
    bytes put in, or is random bytes: exit 0, or 2 with one line on stderr."""
    import contextlib
    import io

    with tempfile.TemporaryDirectory() as tmp:
        folder = _run_folder(Path(tmp) / "run")
        path = folder / name
        text = path.read_bytes()
        if how == "truncate":
            text = text[:data.draw(st.integers(0, len(text)))]
        elif how == "insert":
            at = data.draw(st.integers(0, len(text)))
            text = text[:at] + data.draw(st.binary(min_size=1, max_size=12)) + text[at:]
        else:
            text = data.draw(st.binary(max_size=200))
        path.write_bytes(text)
        for command in ("plot", "oracle"):
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                code = main([command, str(folder)])
            assert code in (0, 2), (command, code, err.getvalue())
            if code == 2:
                lines = [x for x in err.getvalue().splitlines() if x.startswith("sewb")]
                assert len(lines) == 1 and "Traceback" not in err.getvalue(), err.getvalue()
