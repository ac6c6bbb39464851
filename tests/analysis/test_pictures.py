"""Pictures of postures: forward kinematics, resting on the ground, strips (PNG written)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.patches import Polygon
from qlab.analysis import pictures as P
from qlab.analysis.style import new_figure, save_figure
from qlab.errors import QlabError
from qlab.robots import load_robot

CAT = load_robot("caterpillar")


def contacts(pv, tol=1e-6):
    pts = np.vstack([o.polygon for o in pv.outlines])
    low = pts[pts[:, 1] <= pts[:, 1].min() + tol]
    return low[:, 0].min(), low[:, 0].max()


def test_default_views():
    assert P.default_view("caterpillar") == "side"
    assert P.default_view("starfish") == "top"


def test_straight_caterpillar_lies_flat():
    pv = P.posture_view(CAT, 12)
    xmin, xmax, zmin, zmax = pv.extent
    assert pv.pitch_deg == pytest.approx(0.0, abs=1e-9)
    assert (xmax - xmin, zmin, zmax) == pytest.approx((288.0, 0.0, 38.0))  # README: 288 mm long, 38 mm high
    assert len(pv.outlines) == 5  # five boxes
    assert pv.com == pytest.approx((0.0, 19.0))


def test_tips_down_stand_on_the_tips():
    pv = P.posture_view(CAT, 24)  # both tips at -52 deg: a bridge on two tip corners
    assert pv.extent[2] == pytest.approx(0.0, abs=1e-9)
    centre = next(o for o in pv.outlines if o.link == "center")
    assert centre.polygon[:, 1].min() > 20.0  # the body is lifted off the ground
    xl, xr = contacts(pv)
    assert xl < -100 and xr > 100  # only the two tips touch


@pytest.mark.parametrize("pid", range(25))
def test_every_caterpillar_posture_rests_stably(pid):
    pv = P.posture_view(CAT, pid)
    assert pv.extent[2] == pytest.approx(0.0, abs=1e-9)  # something touches z = 0, nothing below
    xl, xr = contacts(pv)
    assert xl - 1e-6 <= pv.com[0] <= xr + 1e-6  # centre of mass over the contact edge
    assert pv.com[1] > 0


def test_mirror_postures_tilt_opposite():
    # 22: front tip down, rear straight; 14: the mirror image (front and rear swapped)
    a, b = P.posture_view(CAT, 22), P.posture_view(CAT, 14)
    assert a.pitch_deg > 1.0  # resting on the lowered front tip lifts the front end
    assert b.pitch_deg == pytest.approx(-a.pitch_deg, abs=1e-9)


def test_body_frame_option():
    pv = P.posture_view(CAT, 22, rest=False)
    assert pv.pitch_deg == 0.0 and pv.extent[2] == pytest.approx(0.0)
    centre = next(o for o in pv.outlines if o.link == "center")
    assert np.ptp(centre.polygon[:, 1]) == pytest.approx(38.0)  # not rotated


@pytest.mark.slow
def test_resting_pitch_matches_pybullet():
    """The quasi-static set-down agrees with PyBullet's settled robot (tilt within 0.5 deg).

    The picture draws the posture's nominal joint angles; the settled robot's joints stop short
    of them by the servo's dead band (2.65 deg) and its deflection under load, so its tilt
    differs by up to 0.36 deg (posture 22).
    """
    from qlab.sim.world import World

    with World("caterpillar") as world:
        for pid in (22, 20, 19, 4, 1):
            world.settle(pid)
            assert world.tilt_deg() == pytest.approx(abs(P.posture_view(CAT, pid).pitch_deg), abs=0.5), pid


def test_starfish_top_view_marks():
    level = P.posture_view("starfish", 40)
    assert level.view == "top" and level.marks == ()
    low = P.posture_view("starfish", 80)  # every leg at -52
    assert len(low.marks) == 4 and {m[2] for m in low.marks} == {P._DOWN}
    hub = next(o for o in low.outlines if o.link == "hub")
    assert np.ptp(hub.polygon[:, 0]) == pytest.approx(100.0)
    # a leg swung out of the plane is shorter seen from above than a level one
    front_level = next(o for o in level.outlines if o.link == "leg_front").polygon[:, 0].max()
    front_low = next(o for o in low.outlines if o.link == "leg_front").polygon[:, 0].max()
    assert front_low < front_level


def test_strip_panels_and_png(tmp_path):
    form, travels = (22, 1, 19, 20, 9), (2.3, 3.8, 26.3, 5.1, 19.1)
    fig, ax = new_figure()
    strip = P.draw_form_strip("caterpillar", form, travels, ax)
    assert strip.panels == 5 and strip.postures == form
    assert np.all(np.diff(strip.centers) > 0)
    texts = [t.get_text() for t in ax.texts]
    assert [t for t in texts if t.isdigit()] == [str(s) for s in form]  # the id over each picture
    assert sum("mm\n" in t for t in texts) == 5  # the travel under each
    assert "50 mm" in texts  # the scale bar
    assert "+26.3 mm\n\u2192 20" in texts
    assert sum(isinstance(p, Polygon) for p in ax.patches) == 5 * 5  # five boxes per posture
    path = save_figure(fig, tmp_path / "strip.png")
    assert path.stat().st_size > 5000


def test_strip_figure_grows_with_the_form(tmp_path):
    small = P.form_strip_figure("caterpillar", (12,), (0.0,))
    big = P.form_strip_figure("starfish", (65, 44, 64, 51), (14.1, 20.3, 11.9, 22.3), title="starfish")
    assert big.get_size_inches()[0] > small.get_size_inches()[0]
    for name, fig in (("small", small), ("big", big)):
        p = save_figure(fig, tmp_path / f"{name}.png")
        assert p.stat().st_size > 2000


def test_user_robot(user_robot_dir, tmp_path):
    """A robot that exists only in the test draws too (grey where the URDF has no material)."""
    spec = load_robot(user_robot_dir)
    assert P.default_view(spec) == "side"
    fig, ax = new_figure()
    strip = P.draw_form_strip(spec, (0, 4, 8), (1.0, -2.0, 3.0), ax)
    assert strip.panels == 3
    assert save_figure(fig, tmp_path / "inchworm.png").stat().st_size > 2000
    pv = P.posture_view(spec, 4)
    assert pv.extent[1] - pv.extent[0] == pytest.approx(160.0)  # 80 mm body + two 40 mm paddles
    assert all(math.isfinite(v) for v in pv.extent)


def test_bad_input():
    fig, ax = new_figure()
    with pytest.raises(QlabError, match="travels"):
        P.draw_form_strip("caterpillar", (2, 14), (1.0,), ax)
    with pytest.raises(QlabError, match="finite"):
        P.draw_form_strip("caterpillar", (2,), (float("nan"),), ax)
    with pytest.raises(QlabError, match="at least one"):
        P.draw_form_strip("caterpillar", (), (), ax)
    with pytest.raises(QlabError, match="out of range"):
        P.posture_view("caterpillar", 25)
    with pytest.raises(QlabError, match="unknown view"):
        P.posture_view("caterpillar", 12, view="front")


def test_importing_the_analysis_keeps_the_matplotlib_backend():
    import subprocess
    import sys

    code = (
        "import matplotlib; matplotlib.use('svg'); import qlab.analysis.style, qlab.analysis.forms, qlab.analysis.planar, "
        "qlab.analysis.slopes, qlab.analysis.studies, qlab.analysis.report; print(matplotlib.get_backend())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "svg"
