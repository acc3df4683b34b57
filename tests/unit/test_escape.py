"""core.escape: cluster bounding sphere, trap detection and back-off breadcrumbs."""

from __future__ import annotations

import numpy as np
import pytest

from vosc_mission.core.escape import TrapMonitor, cluster_sphere
from vosc_mission.core.tuning import EscapeTuning

ESC = EscapeTuning()


def test_cluster_sphere_encloses_the_touching_cluster_only():
    # two spheres touching (gap 0.2 m < TOUCH_GAP) next to the vehicle, a third far away
    centres = np.array([[5.0, 0, 0], [5.0, 4.2, 0], [30.0, 0, 0]])
    radii = np.array([2.0, 2.0, 2.0])
    centre, radius = cluster_sphere(np.array([2.5, 0, 0]), centres, radii, np.zeros((0, 3)))
    np.testing.assert_allclose(centre, [5.0, 2.1, 0.0])
    assert radius == pytest.approx(2.1 + 2.0)
    for c, r in zip(centres[:2], radii[:2], strict=True):
        assert np.linalg.norm(c - centre) + r <= radius + 1e-9
    assert np.linalg.norm(centres[2] - centre) - radii[2] > radius
    # a gap wider than TOUCH_GAP splits the cluster
    apart = centres.copy()
    apart[1, 1] = 4.0 + ESC.touch_gap + 0.1
    centre, radius = cluster_sphere(np.array([2.5, 0, 0]), apart, radii, np.zeros((0, 3)))
    np.testing.assert_allclose(centre, [5.0, 0, 0])
    assert radius == pytest.approx(2.0)


def test_cluster_sphere_seeds_from_the_route_and_none_without_seed():
    centres = np.array([[50.0, 0, 0]])
    radii = np.array([3.0])
    far = np.array([0.0, 0, 0])
    assert cluster_sphere(far, centres, radii, np.zeros((0, 3))) is None
    route = np.array([[x, 0.0, 0.0] for x in range(0, 60, 2)])
    centre, radius = cluster_sphere(far, centres, radii, route)
    np.testing.assert_allclose(centre, centres[0])
    assert radius == pytest.approx(3.0)


def test_trap_monitor_needs_stuck_time_without_progress_or_displacement():
    mon = TrapMonitor(stuck_radius=2.0)
    p = np.zeros(3)
    dt = 0.1
    ticks = int(round(ESC.stuck_time / dt))
    assert not any(mon.update(k * dt, p, 0.0) for k in range(ticks))
    assert mon.update(ticks * dt, p, 0.0)
    # moving on (displacement) or progress along the trajectory is not stuck
    mon = TrapMonitor(stuck_radius=2.0)
    assert not any(mon.update(k * dt, np.array([k * dt * 5.0, 0, 0]), 0.0)
                   for k in range(3 * ticks))
    mon = TrapMonitor(stuck_radius=2.0)
    assert not any(mon.update(k * dt, p, k * dt) for k in range(3 * ticks))


def test_backoff_follows_the_breadcrumbs_until_outside_the_sphere():
    mon = TrapMonitor(stuck_radius=2.0)
    t = 0.0
    for x in np.arange(0.0, 20.0, 0.5):  # flew along x at 2 m/s
        mon.update(t, np.array([x, 0, 0]), 0.0)
        t += 0.25
    p = np.array([19.5, 0, 0])
    mon.trap(t, p, (np.array([25.0, 0, 0]), 8.0), exit_s=1.0)
    assert mon.backoff is not None and mon.active() == []  # not an obstacle while inside
    target = mon.backoff_target(t, p)
    assert target is not None and target[0] < p[0] - 1.0 + 1e-9  # behind, >= 1 m away
    out = np.array([25.0 - 8.0 - ESC.backoff_clear - 0.1, 0, 0])
    assert mon.backoff_target(t, out) is None and mon.backoff is None
    assert len(mon.active()) == 1
    mon.update(t + 1.0, out, progress=1.5)  # progress past the exit: forgotten
    assert mon.active() == []


def test_backoff_that_reaches_no_breadcrumb_is_given_up_with_its_sphere():
    mon = TrapMonitor(stuck_radius=2.0)
    for k, x in enumerate(np.arange(0.0, 10.0, 0.5)):
        mon.update(0.25 * k, np.array([x, 0, 0]), 0.0)
    p, t = np.array([9.5, 0, 0]), 10.0
    mon.trap(t, p, (np.array([12.0, 0, 0]), 6.0), exit_s=5.0)
    assert mon.backoff_target(t + 1.0, p) is not None  # held in place: no crumb reached
    assert mon.backoff_target(t + 1.0 + ESC.backoff_stall + 0.1, p) is None
    assert mon.backoff is None and mon.spheres == []
