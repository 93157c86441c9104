"""EN 1991-2 quantities against the check values quoted in the paper (§2.1, §3.3)."""

import json

import pytest
from typer.testing import CliRunner

from railbridge.cli import app
from railbridge.eurocode import (
    additional_damping,
    chi_ec,
    damping_lower_limit,
    frequency_lower,
    frequency_upper,
    irregularity_factor,
)


@pytest.mark.parametrize(("span", "upper"), [(20.0, 10.08), (25.0, 8.53), (30.0, 7.44), (17.5, 11.14)])
def test_upper_frequency_limit(span, upper):
    assert float(frequency_upper(span)) == pytest.approx(upper, abs=0.005)  # 2 decimals quoted


def test_lower_frequency_limit():
    assert float(frequency_lower(30.0)) == pytest.approx(3.15, abs=0.005)
    assert float(frequency_lower(10.0)) == pytest.approx(8.0)
    assert float(frequency_lower(20.0)) == pytest.approx(4.0)


def test_table_6_6_damping():
    # EN 1991-2 Table 6.6, values worked by hand: steel, L = 10 m: 0.5 + 0.125 x 10 =
    # 1.75 %; prestressed, L >= 20 m: 1.0 %; reinforced, L = 15 m: 1.5 + 0.07 x 5 = 1.85 %.
    assert float(damping_lower_limit(10.0, "steel")) == pytest.approx(0.0175, rel=1e-12)
    assert float(damping_lower_limit(25.0, "prestressed")) == pytest.approx(0.01, rel=1e-12)
    assert float(damping_lower_limit(15.0, "reinforced")) == pytest.approx(0.0185, rel=1e-12)
    assert float(additional_damping(35.0)) == 0.0
    # EN 1991-2 eq. (6.13) at L = 10 m by hand: 0.123 / 0.374 = 0.328877 %.
    assert float(additional_damping(10.0)) == pytest.approx(0.00328877, rel=1e-5)


def test_phi_and_chi_ec():
    # Shortest bridges of the paper's grid: chi_EC from 1.21 (lower EN frequency) ...
    assert float(chi_ec(10.0, float(frequency_lower(10.0)), 90.0)) == pytest.approx(1.21, abs=0.005)
    # ... upward; at the EN upper bound (16.93 Hz) the formula gives 1.64 (the paper quotes 1.62
    # as the paper's upper value, which corresponds to n0 = 16.5 Hz).
    assert float(chi_ec(10.0, 16.5, 90.0)) == pytest.approx(1.62, abs=0.005)
    # alpha = v / 22 below 22 m/s
    assert float(irregularity_factor(10.0, 8.0, 11.0)) == pytest.approx(
        0.5 * float(irregularity_factor(10.0, 8.0, 30.0))
    )
    assert float(chi_ec(10.0, 8.0, 90.0, careful_maintenance=True)) == pytest.approx(
        1 + 0.5 * float(irregularity_factor(10.0, 8.0, 90.0))
    )


def test_eurocode_cli_json():
    res = CliRunner().invoke(app, ["eurocode", "--span", "20", "--frequency", "6", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    for key in (
        "frequency_lower",
        "frequency_upper",
        "damping_steel",
        "damping_prestressed",
        "damping_reinforced",
        "additional_damping",
        "phi",
        "chi_ec",
    ):
        assert key in data
    assert data["frequency_upper"] == pytest.approx(10.08, abs=0.005)
    assert data["damping_steel"] == pytest.approx(0.005)
