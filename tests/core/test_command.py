"""Command signals r(t) (``core/command.py``): the swept sine against its closed form and the
step segments' boundaries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clmpc_app.core.command import Chirp, command_signal


def test_the_chirp_is_its_closed_form_on_its_interval_and_zero_outside():
    c = Chirp(amplitude=0.3, f0=0.1, f1=0.7, t_start=2.0, t_end=12.0)
    t = np.linspace(0.0, 14.0, 1401)
    tau = t - 2.0
    want = 0.3 * np.sin(2 * math.pi * (0.1 * tau + 0.6 * tau ** 2 / 20.0))
    want[(t < 2.0) | (t >= 12.0)] = 0.0
    assert c(t) == pytest.approx(want, abs=1e-12)
    # the boundaries: active from t_start, not at t_end
    edge = c(np.array([2.0, 12.0 - 1e-12, 12.0]))
    assert edge[0] == 0.0 and edge[2] == 0.0        # sin(0) = 0 at t_start, 0 at t_end
    assert c(np.array([12.0 - 1e-12]))[0] != 0.0


def test_the_chirp_crosses_zero_where_its_phase_is_a_multiple_of_pi():
    """Phase 2π(f0 τ + k τ²/2) = nπ with k = (f1 − f0)/(t_end − t_start): the crossings are
    at τ_n = (√(f0² + k n) − f0)/k, 1/(2 f0) apart at the start and 1/(2 f1) at the end."""
    c = Chirp(amplitude=1.0, f0=0.5, f1=2.0, t_start=1.0, t_end=21.0)
    t = np.arange(1.0, 21.0, 1e-4)
    r = c(t)
    crossings = t[1:][np.signbit(r[1:]) != np.signbit(r[:-1])]
    k = 1.5 / 20.0
    n = np.arange(1, crossings.size + 1)
    assert crossings == pytest.approx(1.0 + (np.sqrt(0.25 + k * n) - 0.5) / k, abs=2e-4)
    # phase/π = 50 at t_end: the 50th crossing falls on t_end, where r is already 0
    assert crossings.size == round(2 * (0.5 * 20.0 + k * 20.0 ** 2 / 2)) - 1 == 49


def test_a_step_covers_t0_up_to_but_not_t1_and_a_later_segment_wins():
    dt = 0.01
    t = np.arange(0, 1001) * dt                 # k·dt lands a hair off 5.0 s and 7.0 s
    r = command_signal(t, [(5.0, 7.0, 0.2), (6.0, 8.0, -0.1)])
    assert r[499] == 0.0 and r[500] == 0.2      # from the sample at t = 5.00 s
    assert r[599] == 0.2 and r[600] == -0.1     # the later segment wins on the overlap
    assert r[799] == -0.1 and r[800] == 0.0     # not at t1 = 8.00 s
    assert r.dtype == np.float64


def test_integer_times_give_float_commands_and_the_chirp_lies_under_the_steps():
    r = command_signal([0, 1, 2, 3], [(1.0, 2.0, 0.25)])
    assert r.dtype == np.float64 and r.tolist() == [0.0, 0.25, 0.0, 0.0]
    assert command_signal([0, 1], []).dtype == np.float64
    c = Chirp(amplitude=0.1, f0=0.2, f1=0.2, t_start=0.0, t_end=10.0)
    t = np.array([0.5, 1.5, 2.5])
    r = command_signal(t, [(1.0, 2.0, 0.3)], chirp=c)
    assert r[1] == 0.3
    assert r[[0, 2]] == pytest.approx(0.1 * np.sin(2 * math.pi * 0.2 * t[[0, 2]]))
