"""Property-based fuzzing (hypothesis) of what users type: clutter specs, NAME@VERSION references and
command lines. Every invalid input gets one sentence that names the value, exit status 2 from the
CLI, and no file written; nothing else (no TypeError, no traceback) escapes."""

import copy
import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clutterbench.cli import main
from clutterbench.datagen.clutter import spec_from_user_json
from clutterbench.datasets.registry import parse_ref

EXAMPLE = json.loads((Path(__file__).resolve().parents[1] / "examples" / "three-box-stack.json").read_text())
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

# any JSON value, weighted towards the kinds of mistakes people make
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([0, -0.1, 0.0, 1e9, "0.1", "", "box"]) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8)


@st.composite
def mutated_specs(draw):
    """The working example with one field replaced, added or removed somewhere in it."""
    spec = copy.deepcopy(EXAMPLE)
    k = draw(st.integers(0, len(spec["objects"]) - 1))
    where = draw(st.sampled_from(["param", "new param", "drop param", "category", "object", "pose", "pose item",
                                  "objects", "poses", "root"]))
    value = draw(json_values)
    params = spec["objects"][k]["params"]
    if where == "param":
        params[draw(st.sampled_from(sorted(params)))] = value
    elif where == "new param":
        params[draw(st.sampled_from(["density", "friction", "axis", "radius", "size", "colour"]))] = value
    elif where == "drop param":
        params.pop(draw(st.sampled_from(sorted(params))))
    elif where == "category":
        spec["objects"][k]["category"] = value
    elif where == "object":
        spec["objects"][k] = value
    elif where == "pose":
        spec["poses"][k] = value
    elif where == "pose item":
        spec["poses"][k][draw(st.integers(0, 2))] = value
    elif where in ("objects", "poses"):
        spec[where] = value
    else:
        spec = value
    return spec


def _one_sentence(msg: str, source: str) -> None:
    assert msg and "\n" not in msg, f"not one line: {msg!r}"
    assert "Traceback" not in msg


@FUZZ
@given(mutated_specs())
def test_fuzzed_specs_are_accepted_or_refused_with_one_sentence_naming_the_field(spec):
    try:
        spec_from_user_json(spec, "fuzz.json")
    except ValueError as e:  # the only exception a bad spec may raise
        msg = str(e)
        _one_sentence(msg, "fuzz.json")
        assert msg.startswith("fuzz.json"), msg
        assert any(w in msg for w in ("object", "pose", "'objects'", "'poses'")), f"names no field: {msg}"


@FUZZ
@given(st.text(max_size=30) | st.builds(lambda a, b: f"{a}@{b}", st.text(max_size=10), st.text(max_size=10)))
def test_fuzzed_references_parse_or_name_the_reference(ref):
    try:
        name, version = parse_ref(ref)
    except ValueError as e:
        _one_sentence(str(e), ref)
        assert repr(ref) in str(e) or ref in str(e), f"does not name {ref!r}: {e}"
        return
    assert f"{name}@{version}" == ref


COMMANDS = [
    ["eval", "--scenarios", "{v}", "--out", "{out}"],
    ["eval", "--data", "{v}", "--out", "{out}"],
    ["eval", "--spec", "{spec}", "--target", "{v}", "--methods", "naive", "--no-rerun", "--out", "{out}"],
    ["eval", "--spec", "{spec}", "--target", "0", "--methods", "{v}", "--out", "{out}"],
    ["eval", "--scenarios", "demo", "--episodes", "{v}", "--out", "{out}"],
    ["eval", "--scenarios", "demo", "--relation-threshold", "{v}", "--out", "{out}"],
    ["data", "info", "{v}"],
    ["data", "verify", "{v}"],
    ["datagen", "clutters", "--scenario", "{v}", "--store", "{out}"],
    ["datagen", "directions", "--from", "{v}", "--store", "{out}"],
    ["train", "{v}", "--data", "demo-dynamics@0.1.0", "--out", "{out}"],
    ["train", "ldp-particle", "--data", "{v}", "--out", "{out}"],
    ["report", "{v}"],
    ["scene", "{v}"],
    ["view", "{v}"],
    ["zoo", "info", "{v}"],
]

# values that are wrong for every slot above: unknown names, negative or non-numeric counts, odd text
bad_values = st.sampled_from(["", "-1", "0", "nan", "1e999", "x@", "@1", "no-such-thing@9.9.9", "../..", "demo-clutters",
                              "spoon", "ours,,magic", "3.5", " "]) | st.text(alphabet="abc-@./", min_size=1, max_size=10)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(COMMANDS), bad_values)
def test_fuzzed_command_lines_exit_2_with_one_sentence_and_write_nothing(tmp_path, capsys, cmd, value):
    spec = tmp_path / "spec.json"
    if not spec.exists():
        spec.write_text(json.dumps(EXAMPLE))
    out = tmp_path / "out"
    argv = [a.format(v=value, out=out, spec=spec) for a in cmd]
    before = sorted(p for p in tmp_path.rglob("*"))
    cwd = os.getcwd()
    os.chdir(tmp_path)  # a relative path in the value stays inside the sandbox
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own refusals: usage line + one error line
        code = e.code
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err
    if code == 0:  # a value that happens to be valid somewhere (e.g. --target 0): nothing to check
        return
    assert code == 2, f"{argv}: exit {code}, stderr {err!r}"
    lines = [line for line in err.strip().splitlines() if line.strip()]
    last = lines[-1]
    assert "error:" in last and "Traceback" not in err, f"{argv}: {err!r}"
    assert len([line for line in lines if "error:" in line]) == 1, f"{argv}: more than one error: {err!r}"
    assert sorted(p for p in tmp_path.rglob("*")) == before, f"{argv} wrote files"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutated_specs())
def test_fuzzed_spec_files_through_scene_exit_0_or_2_and_write_only_a_whole_output(tmp_path, capsys, spec):
    path, out = tmp_path / "fuzz.json", tmp_path / "settled.json"
    path.write_text(json.dumps(spec))
    out.unlink(missing_ok=True)
    code = main(["scene", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    if code == 0:
        assert spec_from_user_json(json.loads(out.read_text()), "settled")  # the output is a valid spec again
        return
    assert code == 2 and err.count("\n") == 1 and err.startswith("clutterbench scene: error: "), err
    assert not out.exists()
