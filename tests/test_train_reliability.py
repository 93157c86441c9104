"""Reliability of train files: axles on their own vehicle, axle order, unreadable files,
train size limits and physical ranges of the vehicle keys (issue "Reliability II")."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from railbridge.bridge import Bridge
from railbridge.errors import InputError
from railbridge.trains import (
    MAX_AXLES,
    MAX_FILE_BYTES,
    MAX_TRAIN_LENGTH,
    MAX_VEHICLE_FREQUENCY,
    MAX_VEHICLES,
    MovingForceSpec,
    Train,
    builtin_trains,
    get_train,
    load_train,
    train_from_dict,
)
from railbridge.vehicles import MovingForce, RailVehicle, SprungMass

MOVING_FORCE = {"kind": "moving-force", "length": 20.0, "axles": [2.0, 18.0], "loads": [1.5e5, 1.5e5]}
SPRUNG_MASS = {
    "kind": "sprung-mass",
    "length": 5.0,
    "axles": [2.5],
    "mass": 5750.0,
    "stiffness": 1.595e6,
    "damping": 0.0,
}
RAIL_VEHICLE = {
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
}
VEHICLES = {"moving-force": MOVING_FORCE, "sprung-mass": SPRUNG_MASS, "rail-vehicle": RAIL_VEHICLE}


def write_train(tmp_path: Path, *vehicles: dict, name: str = "t.toml") -> Path:
    """A train file with the given ``[[vehicles]]`` tables."""
    path = tmp_path / name
    path.write_text(tomli_w.dumps({"name": "t", "vehicles": list(vehicles)}))
    return path


def one_line_error(path: Path) -> str:
    """The InputError of loading ``path``; checks it is one line naming the file."""
    with pytest.raises(InputError) as err:
        load_train(path)
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{path}: "), text
    return text


# ---------------------------------------------------------------- 1. axles on their vehicle

# (kind, changed keys, offending key named in the message, offending value, allowed range)
OUTSIDE = [
    ("moving-force", {"axles": [2.0, 21.0]}, "axles[1]", "21 m", "0 .. 20 m"),
    ("moving-force", {"axles": [-2.0, 18.0]}, "axles[0]", "-2 m", "0 .. 20 m"),
    ("sprung-mass", {"axles": [6.0]}, "axles[0]", "6 m", "0 .. 5 m"),
    ("sprung-mass", {"axles": [-0.5]}, "axles[0]", "-0.5 m", "0 .. 5 m"),
    (
        "rail-vehicle",
        {"front_overhang": 6.0},
        "front_overhang + pivot_distance + wheelbase",
        "27.5 m",
        "0 .. 26.5 m",
    ),
    ("rail-vehicle", {"front_overhang": -1.0}, "front_overhang", "-1 m", "0 .. 26.5 m"),
    (
        "rail-vehicle",
        {"pivot_distance": 23.0},
        "front_overhang + pivot_distance + wheelbase",
        "28 m",
        "0 .. 26.5 m",
    ),
]


@pytest.mark.parametrize(
    ("kind", "change", "key", "value", "allowed"), OUTSIDE, ids=[f"{c[0]}-{c[3]}" for c in OUTSIDE]
)
def test_axle_outside_its_vehicle_is_refused(tmp_path, kind, change, key, value, allowed):
    bad = {**VEHICLES[kind], "name": "bad car", **change}
    path = write_train(tmp_path, MOVING_FORCE, bad)
    text = one_line_error(path)
    # The vehicle by index and name, the key, the value and the allowed range.
    for needle in ("vehicles[1]", "'bad car'", kind, key, value, allowed):
        assert needle in text, (needle, text)


@pytest.mark.parametrize(
    "make",
    [
        lambda: MovingForce(5.0, (1.0, 6.0), (1e5, 1e5)),
        lambda: MovingForce(5.0, (-1.0, 4.0), (1e5, 1e5)),
        lambda: MovingForce(5.0, (math.nan,), (1e5,)),
        lambda: SprungMass(5.0, 6.0, 5750.0, 1.6e6),
        lambda: SprungMass(5.0, -0.1, 5750.0, 1.6e6),
        lambda: RailVehicle(
            26.5, 6.0, 19.0, 2.5, 34518.0, 2.12e6, 2615.0, 1476.0, 1813.0, 2.4e6, 8e3, 0.86e6, 40e3
        ),
    ],
    ids=["mf-behind", "mf-ahead", "mf-nan", "sm-behind", "sm-ahead", "rv-behind"],
)
def test_vehicle_classes_refuse_axles_outside(make):
    # Trains built in code (not from a file) get the same guarantee.
    with pytest.raises(ValueError, match="outside the vehicle"):
        make()


def test_axle_exactly_at_either_end_is_allowed(tmp_path):
    rv = {**RAIL_VEHICLE, "front_overhang": 0.0, "length": 21.5}  # rear axle at 21.5 m
    path = write_train(tmp_path, {**MOVING_FORCE, "axles": [0.0, 20.0]}, {**SPRUNG_MASS, "axles": [5.0]}, rv)
    train = load_train(path)
    np.testing.assert_allclose(train.axle_positions, [0, 20, 25, 25, 27.5, 44, 46.5])


@pytest.mark.parametrize("name", list(builtin_trains()))
def test_builtin_trains_have_axles_within_their_vehicles(name):
    train = get_train(name)
    for v in train.vehicles:
        axles = np.asarray(v.axles)
        assert np.all(axles >= 0) and np.all(axles <= v.length), (name, v)
    assert np.all(np.diff(train.axle_positions) > 0), name


# ---------------------------------------------------------------- 1b. axle order: sorted


def order_train(axles: list[float], loads: list[float]) -> Train:
    return train_from_dict(
        {
            "name": "order",
            "vehicles": [
                {"kind": "moving-force", "length": 12.0, "axles": axles, "loads": loads},
                {"kind": "moving-force", "length": 8.0, "axles": [1.0, 7.0], "loads": [9e4, 1.1e5]},
            ],
        }
    )


def test_moving_force_axles_in_any_order_give_the_same_train():
    axles, loads = [1.5, 4.0, 10.5], [1.2e5, 1.9e5, 1.6e5]
    reference = order_train(axles, loads)
    np.testing.assert_array_equal(reference.axle_positions, [1.5, 4.0, 10.5, 13.0, 19.0])
    for perm in itertools.permutations(range(3)):
        t = order_train([axles[k] for k in perm], [loads[k] for k in perm])
        assert t == reference, perm  # the very same vehicles, axles sorted with their loads
        np.testing.assert_array_equal(t.axle_positions, reference.axle_positions)
        np.testing.assert_array_equal(t.axle_loads, reference.axle_loads)


@pytest.mark.filterwarnings("ignore:.*2 modes reach")  # 2 modes: small and fast on purpose
def test_moving_force_axle_order_does_not_change_the_simulated_peaks():
    from railbridge.simulate import simulate

    bridge = Bridge(15.0, 1.5e4 * 15.0, 6.0, 0.02, 2)
    kw = {
        "model": "moving-force",
        "backend": "numpy",
        "workers": 1,
        "points": 7,
        "approach": 2.0,
        "free_vibration": 0.1,
        "time_step": 2e-3,
    }
    front_first = order_train([1.5, 10.5], [1.2e5, 1.9e5])
    rear_first = order_train([10.5, 1.5], [1.9e5, 1.2e5])
    a = simulate(bridge, front_first, [30.0, 55.0], None, **kw)
    b = simulate(bridge, rear_first, [30.0, 55.0], None, **kw)
    for key in ("reference_peak_deflection", "reference_peak_acceleration"):
        assert np.all(a[key].values > 0)
        np.testing.assert_array_equal(a[key].values, b[key].values)


def test_rail_vehicle_bogies_must_not_overlap(tmp_path):
    # Its axles follow from the geometry; wheelbase >= pivot_distance would put the rear
    # bogie's front axle ahead of the front bogie's rear axle.
    path = write_train(tmp_path, {**RAIL_VEHICLE, "name": "coach", "wheelbase": 19.5})
    text = one_line_error(path)
    assert "vehicles[0]" in text and "'coach'" in text and "wheelbase = 19.5 m" in text
    assert "pivot_distance = 19 m" in text


# ---------------------------------------------------------------- 2. unreadable train files


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (None, "is a directory"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary"),
        (b"\xff\xfe\x00n\x00a\x00m\x00e", "binary"),  # UTF-16
        ('name = "Zürich"\n'.encode("latin-1"), "not UTF-8"),
        (b"", "empty"),
        (b"  \n\n", "empty"),
        (b'name = "x"\nvehicles = [', "malformed TOML"),
        (b"a = " + b"[" * 5000 + b"]" * 5000, "nested too deeply"),
        (b"a = " + b"9" * 5000, "malformed TOML"),
    ],
    ids=["directory", "png", "utf16", "latin1", "empty", "blank", "toml", "nested", "huge-int"],
)
def test_unreadable_train_file_is_one_line(tmp_path, content, needle):
    path = tmp_path / "train.toml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    assert needle in one_line_error(path)


def test_utf8_with_byte_order_mark_is_read(tmp_path):
    path = write_train(tmp_path, MOVING_FORCE)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert len(load_train(path).vehicles) == 1


def test_unreadable_permission_is_one_line(tmp_path, monkeypatch):
    path = write_train(tmp_path, MOVING_FORCE)

    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    # chmod does not stop root (the CI user here), so make the open itself fail.
    monkeypatch.setattr(Path, "open", denied)
    assert "permission denied" in one_line_error(path)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs")
def test_fifo_is_refused_without_blocking(tmp_path):
    path = tmp_path / "fifo.toml"
    os.mkfifo(path)
    assert "not a regular file" in one_line_error(path)


def test_oversized_train_file_is_refused(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text('name = "x"\n' + "# padding\n" * (MAX_FILE_BYTES // 10 + 1))
    assert f"limit of {MAX_FILE_BYTES} bytes" in one_line_error(path)


def test_missing_file_and_bad_path_are_one_line(tmp_path):
    assert "not found" in one_line_error(tmp_path / "missing.toml")
    with pytest.raises(InputError) as err:
        load_train("bad\0name.toml")
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------- 3. train size limits


@pytest.mark.parametrize("count", [10**8, 10**400], ids=["1e8", "1e400"])
@pytest.mark.parametrize("kind", list(VEHICLES))
def test_absurd_count_is_refused_before_expanding(tmp_path, monkeypatch, kind, count):
    import railbridge.trains as trains

    # The expansion repeats each vehicle ``range(count)`` times: make a huge range fail
    # at once, so a size check placed after the expansion (or none) fails this test
    # quickly instead of spending minutes and gigabytes.
    def checked_range(*args):
        assert max(args) <= MAX_VEHICLES, "the train was expanded before its size was checked"
        return range(*args)

    monkeypatch.setattr(trains, "range", checked_range, raising=False)
    start = time.perf_counter()
    text = one_line_error(write_train(tmp_path, {**VEHICLES[kind], "count": count}))
    assert time.perf_counter() - start < 1.0
    assert f"limit of {MAX_VEHICLES}" in text and len(text) < 300
    assert (str(count) if count < 10**15 else "about 1e400") in text


def test_too_many_vehicles_is_refused_quickly(tmp_path):
    start = time.perf_counter()
    text = one_line_error(write_train(tmp_path, {**MOVING_FORCE, "count": 2 * 10**6}))
    assert time.perf_counter() - start < 1.0
    assert "2000000 vehicles" in text


def test_too_many_axles_or_too_long_is_refused(tmp_path):
    many = {
        "kind": "moving-force",
        "length": 6.0,
        "axles": [0.5, 1.5, 2.5, 3.5, 4.5, 5.5],
        "loads": [1e5] * 6,
        "count": 1000,
    }
    assert f"6000 axles, more than the limit of {MAX_AXLES}" in one_line_error(write_train(tmp_path, many))
    long = {**RAIL_VEHICLE, "length": 60.0, "count": 200}
    assert f"12000 m long, more than the limit of {MAX_TRAIN_LENGTH:g} m" in one_line_error(
        write_train(tmp_path, long)
    )
    listed = {**MOVING_FORCE, "axles": [1.0] * (MAX_AXLES + 1), "loads": [1.0] * (MAX_AXLES + 1)}
    assert "axles" in one_line_error(write_train(tmp_path, listed))


def test_train_at_the_limits_loads(tmp_path):
    per = MAX_AXLES // MAX_VEHICLES
    length = MAX_TRAIN_LENGTH / MAX_VEHICLES
    vehicle = {
        "kind": "moving-force",
        "length": length,
        "axles": [length * (k + 0.5) / per for k in range(per)],
        "loads": [1e5] * per,
        "count": MAX_VEHICLES,
    }
    train = load_train(write_train(tmp_path, vehicle))
    assert len(train.vehicles) == MAX_VEHICLES and train.axle_positions.size == MAX_AXLES
    assert train.length == pytest.approx(MAX_TRAIN_LENGTH)


# ---------------------------------------------------------------- 4. physical ranges

ABSURD = [
    ("moving-force", "length", 1e-300),
    ("moving-force", "length", 1e300),
    ("moving-force", "loads", [1e-310, 1e5]),
    ("moving-force", "loads", [1e300, 1e5]),
    ("moving-force", "axles", [1e-310, 18.0]),
    ("sprung-mass", "length", 1e-300),
    ("sprung-mass", "mass", 1e-310),
    ("sprung-mass", "mass", 1e300),
    ("sprung-mass", "stiffness", 1e-310),
    ("sprung-mass", "stiffness", 1e300),
    ("sprung-mass", "damping", 1e-310),
    ("sprung-mass", "wheel_mass", 1e-310),
    ("sprung-mass", "axles", [1e-310]),
    ("rail-vehicle", "body_mass", 1e-310),
    ("rail-vehicle", "body_mass", 1e300),
    ("rail-vehicle", "bogie_mass", 1e-310),
    ("rail-vehicle", "body_pitch_inertia", 1e-310),
    ("rail-vehicle", "bogie_pitch_inertia", 1e-300),
    ("rail-vehicle", "wheelset_mass", 1e-310),
    ("rail-vehicle", "primary_stiffness", 1e-310),
    ("rail-vehicle", "secondary_stiffness", 1e300),
    ("rail-vehicle", "primary_damping", 1e-310),
    ("rail-vehicle", "secondary_damping", 1e300),
    ("rail-vehicle", "wheelbase", 1e-300),
    ("rail-vehicle", "pivot_distance", 1e-300),
    ("rail-vehicle", "front_overhang", 1e-310),
    ("rail-vehicle", "length", 1e-300),
]


@pytest.mark.parametrize(("kind", "key", "value"), ABSURD, ids=[f"{k}-{key}-{v}" for k, key, v in ABSURD])
def test_denormal_or_absurd_value_is_refused_at_validation(tmp_path, kind, key, value):
    text = one_line_error(write_train(tmp_path, {**VEHICLES[kind], key: value}))
    assert "vehicles[0]" in text and key in text, text


@pytest.mark.parametrize(
    ("kind", "change"),
    [
        ("sprung-mass", {"mass": 1.0, "stiffness": 1e12}),
        ("rail-vehicle", {"bogie_pitch_inertia": 1.0, "primary_stiffness": 1e9}),
    ],
    ids=["sprung-mass", "rail-vehicle"],
)
def test_vehicle_faster_than_any_railway_vehicle_is_refused(tmp_path, kind, change):
    # Every value alone is within its range; together they vibrate at kHz, which the
    # automatic time step would have to resolve.
    text = one_line_error(write_train(tmp_path, {**VEHICLES[kind], "name": "toy", **change}))
    assert "'toy'" in text and "Hz" in text and f"{MAX_VEHICLE_FREQUENCY:g} Hz limit" in text


@pytest.mark.parametrize(
    ("kind", "key"),
    [
        ("moving-force", "loads"),
        ("sprung-mass", "damping"),
        ("sprung-mass", "wheel_mass"),
        ("rail-vehicle", "wheelset_mass"),
        ("rail-vehicle", "primary_damping"),
        ("rail-vehicle", "secondary_damping"),
        ("rail-vehicle", "front_overhang"),
    ],
)
def test_exact_zero_stays_allowed(tmp_path, kind, key):
    # 0 means "none" (undamped benchmark, massless wheel, unloaded axle, axle at the front).
    value = [0.0, 1e5] if key == "loads" else 0.0
    change = {key: value}
    if key == "front_overhang":
        change["length"] = 26.5
    assert len(load_train(write_train(tmp_path, {**VEHICLES[kind], **change})).vehicles) == 1


@pytest.mark.parametrize(
    "make",
    [
        lambda: SprungMass(5.0, 2.5, 1e-310, 1.6e6),
        lambda: SprungMass(5.0, 2.5, 5750.0, 1.6e6, 1e-310),
        lambda: MovingForce(1e-310, (0.0,), (1e5,)),
        lambda: RailVehicle(
            26.5, 2.5, 19.0, 2.5, 1e-310, 2.12e6, 2615.0, 1476.0, 1813.0, 2.4e6, 8e3, 0.86e6, 40e3
        ),
    ],
    ids=["sm-mass", "sm-damping", "mf-length", "rv-body-mass"],
)
def test_vehicle_classes_refuse_denormals(make):
    with pytest.raises(ValueError, match="denormal"):
        make()


def test_spec_sorts_only_for_the_size_count():
    # The spec keeps the file's order (the vehicle class sorts), counting axles the same.
    spec = MovingForceSpec.model_validate({**MOVING_FORCE, "axles": [18.0, 2.0]})
    assert spec.axles == [18.0, 2.0] and spec.n_axles == 2
    assert spec.build().axles == (2.0, 18.0)


def test_a_train_with_no_load_at_all_is_refused_where_check_sees_it(tmp_path):
    """Every axle load 0: every peak is 0 and every amplification 0 / 0. ``check`` accepted
    it and ``run`` then failed after writing (an internal error in its summary)."""
    train = write_train(tmp_path, {**VEHICLES["moving-force"], "loads": [0.0, 0.0]})
    with pytest.raises(InputError, match=r"t.toml: vehicles: every axle load is 0: the train puts no load"):
        load_train(train)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[train]\nfile = "{train.name}"\n[analysis]\nspeeds = [60]\nprofiles = 2\n')
    res = subprocess.run(
        [sys.executable, "-m", "railbridge.cli", "check", str(cfg)], capture_output=True, text=True
    )
    assert res.returncode == 2 and "every axle load is 0" in res.stderr and "(got" not in res.stderr
