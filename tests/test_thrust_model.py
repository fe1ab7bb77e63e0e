"""Onboard thrust model: commanded specific force and mass from thruster commands."""

import numpy as np
import pytest

from evnav.control.thrusters import mini_aercam, propellant_used
from evnav.messages import ThrusterCommand
from evnav.nav.thrust_model import ThrustModel


def test_thruster_specific_forces_add_up_to_the_impulse():
    v = mini_aercam()
    lay = v.layout
    tm = ThrustModel(lay.dirs_B, lay.thrust_N, v.mass_kg, lay.isp_s)
    on = np.zeros(lay.n)
    on[0], on[1], on[4] = 0.03, 0.05, 0.10  # two +x thrusters, one +y
    tm.command(ThrusterCommand(t=2.0, period_s=0.1, on_time_s=on))
    m = v.mass_kg - propellant_used(on, lay)
    assert tm.mass_kg == pytest.approx(m, rel=1e-12)
    # over the whole period: impulse / (m T), summed independently per thruster
    expect = sum(on[i] * lay.thrust_N * lay.dirs_B[i] for i in range(lay.n)) / (m * 0.1)
    np.testing.assert_allclose(tm.thruster_specific_forces(2.0, 2.1).sum(axis=1), expect, rtol=1e-12)
    # the 10 ms steps add up to the period mean
    steps = [tm.thruster_specific_forces(2.0 + k * 0.01, 2.0 + (k + 1) * 0.01).sum(axis=1) for k in range(10)]
    np.testing.assert_allclose(np.mean(steps, axis=0), expect, rtol=1e-12)
    # after the longest pulse nothing is on
    np.testing.assert_array_equal(tm.thruster_specific_forces(2.1, 2.11), np.zeros((3, lay.n)))


def test_bad_commands():
    v = mini_aercam()
    tm = ThrustModel(v.layout.dirs_B, v.layout.thrust_N, v.mass_kg, v.layout.isp_s)
    tm.command(ThrusterCommand(t=1.0, period_s=0.1, on_time_s=np.zeros(12)))
    with pytest.raises(ValueError, match="backwards"):
        tm.command(ThrusterCommand(t=0.5, period_s=0.1, on_time_s=np.zeros(12)))
    with pytest.raises(ValueError, match="on_time_s"):
        tm.command(ThrusterCommand(t=2.0, period_s=0.1, on_time_s=np.full(12, np.nan)))
    with pytest.raises(ValueError, match="mass_kg"):
        ThrustModel(v.layout.dirs_B, 0.02, -1.0, 27.0)


def test_command_with_the_checked_propellant_is_the_command():
    """``command(cmd, propellant_for(cmd))`` (the fusion buffer's one check) leaves the model where
    ``command(cmd)`` does: the mass down by the impulse over Isp g0 (``propellant_used``)."""
    v = mini_aercam()
    lay = v.layout
    a, b = (ThrustModel(lay.dirs_B, lay.thrust_N, v.mass_kg, lay.isp_s, propellant_kg=0.3) for _ in range(2))
    on = np.zeros(lay.n)
    on[2], on[7] = 0.04, 0.09
    cmd = ThrusterCommand(t=1.0, period_s=0.1, on_time_s=on)
    a.command(cmd)
    b.command(cmd, b.propellant_for(cmd))
    assert a.snapshot() == b.snapshot()
    assert b.mass_kg == pytest.approx(v.mass_kg - propellant_used(on, lay), rel=1e-12)
