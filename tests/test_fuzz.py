"""Fuzzing the TOML loaders: every malformed input gives one line and exit 2, never a traceback."""

import os
import string
import tomllib

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from railbridge.cli import app
from railbridge.config import load_study
from railbridge.errors import InputError
from railbridge.trains import load_train

RUN = {
    "bridge": {"span": 30.0, "mass": 9.47e5, "frequency": 3.15, "damping": 0.01, "modes": 5},
    "train": {"name": "railjet", "model": "interaction"},
    "irregularity": {"psd": "german", "quality": 1.0, "harmonics": 1000, "wavelengths": [2.0, 100.0]},
    "analysis": {
        "speeds": {"start": 10.0, "stop": 90.0, "step": 1.0},
        "profiles": 150,
        "seed": 2019,
        "time_step": "auto",
        "approach": 10.0,
        "free_vibration": 1.0,
        "points": 61,
    },
    "statistics": {"pf": 1e-3, "resamples": 5000},
}
TRAIN = {
    "name": "t",
    "vehicles": [
        {"kind": "moving-force", "length": 20.0, "axles": [2.0, 18.0], "loads": [1.5e5, 1.5e5]},
        {
            "kind": "sprung-mass",
            "length": 5.0,
            "axles": [2.5],
            "mass": 5750.0,
            "stiffness": 1.595e6,
            "damping": 0.0,
        },
        {
            "kind": "rail-vehicle",
            "length": 26.5,
            "front_overhang": 2.5,
            "pivot_distance": 19.0,
            "wheelbase": 2.5,
            "body_mass": 34518.0,
            "body_pitch_inertia": 2.12e6,
            "bogie_mass": 2615.0,
            "bogie_pitch_inertia": 1476.0,
            "wheelset_mass": 1813.0,
            "primary_stiffness": 2.4e6,
            "primary_damping": 8e3,
            "secondary_stiffness": 0.86e6,
            "secondary_damping": 40e3,
            "count": 2,
        },
    ],
}
STUDY = {
    "preset": "quick",
    "grid": {
        "spans": {"start": 10.0, "stop": 20.0, "step": 10.0},
        "frequencies": 2,
        "masses": 1,
        "damping": ["steel"],
        "qualities": [0.5],
    },
    "analysis": {"speeds": {"start": 40, "stop": 90, "step": 10}, "profiles": 20},
    "execution": {"task_systems": 1, "store_peaks": True},
}

# Deterministic in CI (a fixed set of examples), exploring new ones on developers' machines.
SETTINGS = settings(
    max_examples=int(os.environ.get("RAILBRIDGE_FUZZ_EXAMPLES", "150")),
    deadline=None,
    derandomize=os.environ.get("CI") == "true",
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(-1e3, 1e3), max_size=4),
    st.fixed_dictionaries({"x": st.integers(0, 3)}),
)


def _paths(d, prefix=()):
    for k, v in d.items():
        yield (*prefix, k)
        if isinstance(v, dict):
            yield from _paths(v, (*prefix, k))
        elif isinstance(v, list):
            for i, item in enumerate(v):
                if isinstance(item, dict):  # a table of an array of tables: its keys
                    yield from _paths(item, (*prefix, k, i))
                else:  # an item of a list of numbers or words
                    yield (*prefix, k, i)


@st.composite
def mutated(draw, base):
    import copy

    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for p in path[:-1]:
            parent = parent[p]
        key = path[-1]
        action = draw(st.sampled_from(["delete", "replace", "rename", "scale"]))
        if isinstance(parent, list):
            action = "replace"
        if action == "delete":
            del parent[key]
        elif action == "replace":
            parent[key] = draw(junk)
        elif action == "rename":
            parent[key + draw(st.sampled_from(["s", "_", "x"]))] = parent.pop(key)
        elif isinstance(parent[key], int | float) and not isinstance(parent[key], bool):
            parent[key] = parent[key] * draw(st.sampled_from([-1, 0, 1e9, -1e-9]))
    return doc


def _text(doc, draw_cut=None):
    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items() if v is not None}
        if isinstance(x, list):
            return [clean(v) for v in x if v is not None]
        return x

    return tomli_w.dumps(clean(doc))


def _one_line_exit_2(result):
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert result.exit_code in (0, 2), result.output
    if result.exit_code == 2:
        lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
        assert len(lines) == 1, result.output
        assert lines[0].startswith("error:")


def _a_number_made_a_word(base, doc) -> bool:
    """Whether ``doc`` gives true/false or text (other than ``"auto"``) where ``base`` has
    a number: pydantic alone read those as numbers (``true`` as 1), railbridge refuses them."""
    if isinstance(base, dict) and isinstance(doc, dict):
        return any(_a_number_made_a_word(base[k], doc[k]) for k in base.keys() & doc.keys())
    if isinstance(base, list) and isinstance(doc, list) and len(base) == len(doc):
        return any(map(_a_number_made_a_word, base, doc))
    number = isinstance(base, int | float) and not isinstance(base, bool)
    return number and isinstance(doc, bool | str) and doc != "auto"


runner = CliRunner()


@SETTINGS
@given(doc=mutated(RUN))
def test_fuzz_run_config(tmp_path_factory, doc):
    f = tmp_path_factory.mktemp("fz") / "c.toml"
    f.write_text(_text(doc))
    res = runner.invoke(app, ["check", str(f)])
    _one_line_exit_2(res)
    assert res.exit_code == 2 or not _a_number_made_a_word(RUN, doc)


@SETTINGS
@given(text=st.text(alphabet=string.printable, max_size=200))
def test_fuzz_random_text(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("fz") / "c.toml"
    f.write_text(text)
    _one_line_exit_2(runner.invoke(app, ["check", str(f)]))
    _one_line_exit_2(runner.invoke(app, ["trains", "show", str(f)]))


@SETTINGS
@given(doc=mutated(RUN), cut=st.integers(1, 400))
def test_fuzz_truncated_run_config(tmp_path_factory, doc, cut):
    f = tmp_path_factory.mktemp("fz") / "c.toml"
    f.write_text(_text(doc)[:cut])
    _one_line_exit_2(runner.invoke(app, ["check", str(f)]))


@SETTINGS
@given(doc=mutated(TRAIN))
def test_fuzz_train_file(tmp_path_factory, doc):
    f = tmp_path_factory.mktemp("fz") / "t.toml"
    f.write_text(_text(doc))
    res = runner.invoke(app, ["trains", "show", str(f)])
    _one_line_exit_2(res)
    assert res.exit_code == 2 or not _a_number_made_a_word(TRAIN, doc)
    try:
        load_train(f)
    except InputError as exc:  # either outcome is fine; a rejection must be one line
        assert "\n" not in str(exc)  # noqa: PT017


@SETTINGS
@given(doc=mutated(STUDY))
def test_fuzz_study_file(tmp_path_factory, doc):
    f = tmp_path_factory.mktemp("fz") / "s.toml"
    f.write_text(_text(doc))
    try:
        spec = load_study(f)
    except InputError as exc:  # either outcome is fine; a rejection must be one line
        assert "\n" not in str(exc) and str(exc)  # noqa: PT017
        return
    assert not _a_number_made_a_word(STUDY, doc)
    assert spec.n_systems >= 1 and all(v > 0 for v in spec.speeds)


def test_unmutated_documents_are_valid(tmp_path):
    # The fuzzers start from valid documents: make sure they are.
    (tmp_path / "c.toml").write_text(_text(RUN))
    assert runner.invoke(app, ["check", str(tmp_path / "c.toml")]).exit_code == 0
    (tmp_path / "t.toml").write_text(_text(TRAIN))
    assert len(load_train(tmp_path / "t.toml").vehicles) == 4
    (tmp_path / "s.toml").write_text(_text(STUDY))
    assert load_study(tmp_path / "s.toml").n_systems == 4
    # The serializer the fuzzers use writes the documents faithfully.
    for doc in (RUN, TRAIN, STUDY):
        assert tomllib.loads(_text(doc)) == doc


ASSESS = {
    "bridge": {
        "span": 20.0,
        "mass_per_length": 25e3,
        "frequency": 6.0,
        "structure": "prestressed",
        "lower_mass": 4.5e5,
        "upper_mass": 5.5e5,
    },
    "line": {"speed_kmh": 250.0, "track": "ballasted"},
    "trains": {"names": ["hslm-a1", "ice2"], "interaction": "none"},
    "irregularity": {"quality": 1.0, "profiles": 20, "seed": 1, "speed_step": 5.0},
}


@settings(SETTINGS, max_examples=int(os.environ.get("RAILBRIDGE_FUZZ_EXAMPLES", "40")))
@given(doc=mutated(ASSESS))
def test_fuzz_assess_config_and_run(tmp_path_factory, doc):
    """Whatever the assessment loader accepts, the assessment finishes with finite numbers;
    anything else is one InputError line."""
    import math

    from railbridge.assess import assess
    from railbridge.config import assessment_arguments, load_assessment

    f = tmp_path_factory.mktemp("fz") / "b.toml"
    f.write_text(_text(doc))
    try:
        kwargs = assessment_arguments(load_assessment(f))
    except InputError as exc:
        refused = str(exc)
    else:
        refused = None
    if refused is not None:
        assert "\n" not in refused
        return
    assert not _a_number_made_a_word(ASSESS, doc)
    # At most two trains, without the Monte Carlo part: the moving-force check is what a
    # mutated bridge or line changes.
    kwargs.update(trains=(kwargs["trains"] or ["hslm-a1"])[:2], interaction_train=None)
    try:
        result = assess(**kwargs)
    except InputError as exc:
        refused = str(exc)
    if refused is not None:
        # Refused after validation: a span below 7 m (HSLM-B), a bridge whose mass or stiffness
        # gives a frequency outside 0.1-200 Hz, or too many modes for the memory.
        assert any(why in refused for why in ("HSLM-B", "assessment analyses", "fewer modes")), refused
        return
    gov = result.summary["governing"]
    assert math.isfinite(gov["peak_acceleration"]) and gov["peak_acceleration"] >= 0
    assert math.isfinite(gov["speed"]) and result.summary["acceleration_verdict"] in ("met", "exceeded")
