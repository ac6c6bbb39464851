"""Pictures of postures: a motion form as a strip of robot silhouettes ([Hara] Fig. 7, 10, 13).

[Hara] draws each motion form as the robot in each posture of the cycle, the posture id
written over each picture. This module draws the same from the URDF alone (no simulator): the
joint angles of a posture (:meth:`qlab.robots.RobotSpec.target_angles`, held joints included)
go through yourdfpy forward kinematics, and every box of every link's collision geometry is
projected onto the view plane.

Views:

- ``"side"`` (x-z, the caterpillar; chosen when every actuated joint turns about the body's y
  axis): the robot **rests on the ground**. Its body frame is not its resting pose (with a
  tip at -52 deg the tip points into the ground), so the silhouette is set down quasi-
  statically: the lowest point of the x-z convex hull touches the ground and the outline tips
  about its contact point towards the centre of mass until the centre of mass lies over the
  contact edge (a robot placed on the floor and allowed to fall over, without sliding or
  bouncing). The ground is z = 0.
- ``"top"`` (x-y, the starfish; every other robot): the body frame seen from above, hub drawn
  level (the small tilt a resting starfish takes is not drawn); each enabled joint's moving
  link is marked raised (up triangle) or lowered (down triangle) by its angle's sign, level
  links are unmarked, since height is invisible from above. Boxes are drawn bottom first, so
  a raised leg covers the hub's edge and a lowered one slips under it.

Public API (robot: a name or :class:`qlab.robots.RobotSpec`; lengths in mm):

- ``default_view(robot) -> str``
- ``posture_view(robot, posture_id, *, view=None, rest=True) -> PostureView``
- ``draw_posture(pv, ax, *, offset=0.0) -> None``
- ``draw_form_strip(robot, form, travels, ax, *, view=None, unit="mm", rest=True) -> Strip``:
  the postures side by side, id over each, the travel of the step leaving it (and where it
  goes) under it.
- ``form_strip_figure(robot, form, travels, *, view=None, unit="mm", title=None) -> Figure``
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from qlab.errors import QlabError
from qlab.robots import RobotSpec, load_robot

__all__ = [
    "VIEWS",
    "LinkOutline",
    "PostureView",
    "Strip",
    "default_view",
    "posture_view",
    "draw_posture",
    "draw_form_strip",
    "form_strip_figure",
]

VIEWS = ("side", "top")
_PLANE = {"side": (0, 2), "top": (0, 1)}  # view-plane axes (x right, then up)
_DEPTH = {"side": 1, "top": 2}  # axis along the line of sight (drawing order)
_TOL = 1e-6  # mm, contact tolerance of the resting computation
_UP, _DOWN = "\u25b2", "\u25bc"  # top-view marks of a raised / lowered moving link


def _spec(robot) -> RobotSpec:
    return robot if isinstance(robot, RobotSpec) else load_robot(robot)


@lru_cache(maxsize=8)
def _urdf(path: str):
    import yourdfpy

    return yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=False)


@dataclass(frozen=True, eq=False)
class LinkOutline:
    """One box of one link, projected on the view plane.

    Attributes:
        link: link name.
        polygon: (N, 2) outline vertices in mm (x right, z or y up), counter-clockwise.
        depth: mean coordinate along the line of sight (mm); nearer boxes are drawn last.
        color: RGBA of the link's visual material (grey if it has none).
    """

    link: str
    polygon: np.ndarray
    depth: float
    color: tuple[float, float, float, float]


@dataclass(frozen=True, eq=False)
class PostureView:
    """A robot in one posture, ready to draw.

    Attributes:
        robot: robot name.
        posture: posture id.
        view: "side" or "top".
        outlines: link boxes, in drawing order.
        marks: (x, y, text) labels to draw (top view: up/down marks of the moving links).
        com: (2,) centre of mass in the view plane (mm).
        pitch_deg: rotation applied to set the robot down (side view; positive lifts the
            front, +x, end), 0 for the top view or ``rest=False``.
        extent: (xmin, xmax, ymin, ymax) of the outlines, mm.
    """

    robot: str
    posture: int
    view: str
    outlines: tuple[LinkOutline, ...]
    marks: tuple[tuple[float, float, str], ...]
    com: np.ndarray
    pitch_deg: float
    extent: tuple[float, float, float, float]


@dataclass(frozen=True)
class Strip:
    """What :func:`draw_form_strip` drew.

    Attributes:
        postures: posture id of each panel, in order.
        travels: travel written under each panel (the step leaving that posture).
        centers: x of each panel's centre on the axes (mm).
        panels: number of posture panels.
    """

    postures: tuple[int, ...]
    travels: tuple[float, ...]
    centers: tuple[float, ...]
    panels: int


def default_view(robot) -> str:
    """The view that shows a robot's motion: "side" for a planar crawler, else "top".

    "side" when every actuated joint turns about the body's y axis (the caterpillar).
    """
    spec = _spec(robot)
    u = _urdf(str(spec.urdf_path))
    u.update_cfg({name: 0.0 for name in u.actuated_joint_names})
    for j in spec.joints:
        joint = u.joint_map[j.name]
        axis = u.get_transform(joint.parent)[:3, :3] @ joint.origin[:3, :3] @ np.asarray(joint.axis, dtype=float)
        if abs(abs(axis[1]) - 1.0) > 1e-6:
            return "top"
    return "side"


def _box_corners(size: np.ndarray) -> np.ndarray:
    half = np.asarray(size, dtype=float) / 2.0
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return signs * half


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain), counter-clockwise, no repeated end point."""
    pts = np.unique(np.round(points, 9), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _rotate(points: np.ndarray, pivot: np.ndarray, theta: float) -> np.ndarray:
    """Turn (N, 2) points counter-clockwise by ``theta`` radians about ``pivot``."""
    c, s = math.cos(theta), math.sin(theta)
    rel = points - pivot
    return pivot + rel @ np.array([[c, s], [-s, c]])


def _rest_transform(points: np.ndarray, com: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Rigid 2-D motion that sets the outline down on z = 0, quasi-statically.

    Args:
        points: (N, 2) x-z points of the robot (mm).
        com: (2,) centre of mass (mm).

    Returns:
        (total counter-clockwise angle in radians, 2x2 rotation R, translation t) such that
        ``points @ R.T + t`` rests on z = 0 with the COM over its contact edge.
    """
    hull = _hull(points)
    cur = hull.astype(float).copy()
    c = np.asarray(com, dtype=float).copy()
    total = 0.0
    for _ in range(len(hull) + 2):
        zmin = cur[:, 1].min()
        touch = np.flatnonzero(cur[:, 1] <= zmin + _TOL)
        xl, xr = cur[touch, 0].min(), cur[touch, 0].max()
        if xl - _TOL <= c[0] <= xr + _TOL:
            break
        if c[0] > xr:  # tips forward (+x side down): clockwise about the right-most contact
            p = cur[touch[np.argmax(cur[touch, 0])]]
            cand = cur[:, 0] > p[0] + _TOL
            theta = -np.min(np.arctan2(cur[cand, 1] - p[1], cur[cand, 0] - p[0]))
        else:  # tips backward: counter-clockwise about the left-most contact
            p = cur[touch[np.argmin(cur[touch, 0])]]
            cand = cur[:, 0] < p[0] - _TOL
            theta = np.min(np.arctan2(cur[cand, 1] - p[1], p[0] - cur[cand, 0]))
        cur = _rotate(cur, p, theta)
        c = _rotate(c[None, :], p, theta)[0]
        total += theta
    co, si = math.cos(total), math.sin(total)
    rot = np.array([[co, -si], [si, co]])
    shift = c - rot @ np.asarray(com, dtype=float)  # where the motion takes the COM
    shift[1] -= cur[:, 1].min()
    return total, rot, shift


def posture_view(robot, posture_id: int, *, view: str | None = None, rest: bool = True) -> PostureView:
    """Forward kinematics of one posture, projected for drawing (mm).

    Args:
        robot: a robot name or :class:`qlab.robots.RobotSpec`.
        posture_id: the posture (the project docs ids).
        view: "side" (x-z) or "top" (x-y); default :func:`default_view`.
        rest: side view only: set the robot down on z = 0 (module docstring); False draws the
            body frame with its lowest point at z = 0.

    Raises:
        QlabError: unknown view, bad posture id, a link geometry other than a box.
    """
    spec = _spec(robot)
    pid = spec.check_posture(posture_id)
    view = default_view(spec) if view is None else view
    if view not in VIEWS:
        raise QlabError(f"unknown view {view!r}; choose one of {', '.join(VIEWS)}")
    u = _urdf(str(spec.urdf_path))
    targets = spec.target_angles(pid)
    cfg = {name: math.radians(float(targets.get(name, 0.0))) for name in u.actuated_joint_names}
    u.update_cfg(cfg)
    boxes = []  # (link, (8, 3) corners in mm, rgba)
    mass, moment = 0.0, np.zeros(3)
    for name, link in u.link_map.items():
        tf = u.get_transform(name)
        rgba = (0.5, 0.5, 0.5, 1.0)
        for vis in link.visuals or []:
            if vis.material is not None and vis.material.color is not None:
                rgba = tuple(float(x) for x in vis.material.color.rgba)
                break
        for col in link.collisions or []:
            geom = col.geometry
            if geom.box is None:
                raise QlabError(f"{spec.name}: link {name!r} has a non-box collision geometry; only boxes are drawn")
            origin = col.origin if col.origin is not None else np.eye(4)
            m = tf @ origin
            corners = _box_corners(geom.box.size) @ m[:3, :3].T + m[:3, 3]
            boxes.append((name, corners * 1000.0, rgba))
        if link.inertial is not None and link.inertial.mass:
            org = link.inertial.origin if link.inertial.origin is not None else np.eye(4)
            mass += float(link.inertial.mass)
            moment += float(link.inertial.mass) * (tf @ org)[:3, 3] * 1000.0
    if not boxes:
        raise QlabError(f"{spec.name}: the URDF has no box collision geometry to draw")
    com3 = moment / mass if mass > 0 else np.mean(np.vstack([b[1] for b in boxes]), axis=0)
    ax0, ax1 = _PLANE[view]
    flat = [(name, c[:, [ax0, ax1]], float(c[:, _DEPTH[view]].mean()), rgba) for name, c, rgba in boxes]
    com = com3[[ax0, ax1]]
    pitch = 0.0
    if view == "side":
        allpts = np.vstack([f[1] for f in flat])
        if rest:
            pitch, rot, shift = _rest_transform(allpts, com)
        else:
            rot, shift = np.eye(2), np.array([0.0, -allpts[:, 1].min()])
        flat = [(n, p @ rot.T + shift, d, c) for n, p, d, c in flat]
        com = rot @ com + shift
    outlines = [LinkOutline(n, _hull(p), d, c) for n, p, d, c in flat]
    if view == "side":
        outlines.sort(key=lambda o: -o.depth)  # looking along +y: larger y is farther
    else:
        outlines.sort(key=lambda o: o.depth)  # looking down: lower boxes first
    marks = []
    if view == "top":
        angles = dict(zip(spec.order, spec.posture_angles(pid), strict=True))
        for jname, angle in angles.items():
            child = u.joint_map[jname].child
            pts = [o.polygon for o in outlines if o.link == child]
            if pts:
                centre = np.vstack(pts).mean(axis=0)
                if angle != 0:
                    marks.append((float(centre[0]), float(centre[1]), _UP if angle > 0 else _DOWN))
    allv = np.vstack([o.polygon for o in outlines])
    extent = (float(allv[:, 0].min()), float(allv[:, 0].max()), float(allv[:, 1].min()), float(allv[:, 1].max()))
    return PostureView(
        robot=spec.name,
        posture=pid,
        view=view,
        outlines=tuple(outlines),
        marks=tuple(marks),
        com=np.asarray(com, dtype=float),
        pitch_deg=math.degrees(pitch),
        extent=extent,
    )


def draw_posture(pv: PostureView, ax, *, offset: float = 0.0) -> None:
    """Draw one posture's outlines on ``ax`` shifted right by ``offset`` mm.

    Args:
        pv: from :func:`posture_view`.
        ax: matplotlib Axes (use an equal aspect ratio).
        offset: horizontal shift (mm).
    """
    from matplotlib.patches import Polygon

    shift = np.array([offset, 0.0])
    for o in pv.outlines:
        ax.add_patch(Polygon(o.polygon + shift, closed=True, facecolor=o.color, edgecolor="black", linewidth=0.6))
    for x, y, text in pv.marks:
        ax.text(x + offset, y, text, ha="center", va="center", fontsize=7, color="white")
    if pv.view == "side":
        ax.plot(pv.com[0] + offset, pv.com[1], marker="+", color="white", ms=4, mew=1.0)


def strip_pitch(robot, forms, *, view: str | None = None, rest: bool = True) -> float:
    """One picture pitch (mm) wide enough for every posture of ``forms``: strips drawn with it share a scale."""
    spec = _spec(robot)
    widths = [
        (v.extent[1] - v.extent[0])
        for f in forms
        for v in (posture_view(spec, int(p), view=view, rest=rest) for p in f)
    ]
    return max(widths) * 1.15 + 20.0


def draw_form_strip(
    robot,
    form: Sequence[int],
    travels: Sequence[float],
    ax,
    *,
    view: str | None = None,
    unit: str = "mm",
    rest: bool = True,
    slots: int | None = None,
    scale_bar_mm: float | None = 50.0,
    pitch: float | None = None,
) -> Strip:
    """Draw a motion form as a row of posture pictures ([Hara] Fig. 7, 10, 13).

    Over each picture: its posture id. Under it: the travel of the step that leaves it and
    the posture it goes to (the last step closes the cycle), e.g. ``+26.3 mm -> 4``.

    Args:
        robot: a robot name or :class:`qlab.robots.RobotSpec`.
        form: posture ids of the cycle, in order.
        travels: travel of each step (``unit``), e.g. from :func:`qlab.analysis.forms.form_travels`.
        ax: matplotlib Axes; its aspect is set equal and its frame hidden.
        view: "side" or "top" (default :func:`default_view`).
        unit: unit written after each travel.
        rest: side view: set each posture down on the ground (see :func:`posture_view`).
        slots: postures the axis is wide enough for (default ``len(form)``); give every row of
            a figure the same ``slots`` and the robot is drawn at one scale in all of them.
        scale_bar_mm: length of a scale bar drawn under the last slot (None: none).
        pitch: distance between picture centres in mm (default from this form's postures; use
            :func:`strip_pitch` over all rows of a figure for one scale everywhere).

    Returns:
        A :class:`Strip` describing the panels drawn.
    """
    spec = _spec(robot)
    form = tuple(int(s) for s in form)
    travels = tuple(float(t) for t in travels)
    if not form:
        raise QlabError("a motion form needs at least one posture")
    if len(travels) != len(form):
        raise QlabError(f"{len(form)} postures but {len(travels)} travels (one per step)")
    if not np.isfinite(travels).all():
        raise QlabError("travels must be finite numbers")
    views = [posture_view(spec, s, view=view, rest=rest) for s in form]
    if pitch is None:
        pitch = max(v.extent[1] - v.extent[0] for v in views) * 1.15 + 20.0
    ylo = min(v.extent[2] for v in views)
    yhi = max(v.extent[3] for v in views)
    top = yhi + 0.05 * pitch
    bottom = ylo - 0.05 * pitch
    centers = []
    for i, v in enumerate(views):
        cx = i * pitch
        offset = cx - (v.extent[0] + v.extent[1]) / 2.0
        draw_posture(v, ax, offset=offset)
        centers.append(cx)
        if v.view == "side":
            ax.plot([cx - pitch * 0.45, cx + pitch * 0.45], [0, 0], color="#8c6d46", lw=1.5, solid_capstyle="butt")
        ax.text(cx, top, str(v.posture), ha="center", va="bottom", fontsize=11, fontweight="bold")
        nxt = form[(i + 1) % len(form)]
        ax.text(
            cx,
            bottom,
            f"{travels[i]:+.1f} {unit}\n\u2192 {nxt}",
            ha="center",
            va="top",
            fontsize=8,
            linespacing=1.3,
        )
    if views[0].view == "top":
        ax.text(
            -pitch / 2,
            bottom - 0.2 * pitch,
            f"{_UP} raised  {_DOWN} lowered (unmarked: level); x right, y up",
            ha="left",
            va="top",
            fontsize=6.5,
            color="#444444",
        )
    n_slots = max(len(form), int(slots or 0))
    room = 0.5 * pitch if scale_bar_mm else 0.0  # the scale bar's own place, right of the last slot
    if scale_bar_mm:
        x1 = (n_slots - 0.5) * pitch + room - 0.05 * pitch
        y = bottom - 0.12 * pitch
        ax.plot([x1 - scale_bar_mm, x1], [y, y], color="#222222", lw=2, solid_capstyle="butt")
        ax.text(x1 - scale_bar_mm / 2, y - 0.03 * pitch, f"{scale_bar_mm:g} mm", ha="center", va="top", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlim(-pitch / 2, (n_slots - 0.5) * pitch + room)
    legend_room = 0.1 * pitch if views[0].view == "top" else 0.0
    ax.set_ylim(bottom - 0.16 * pitch - legend_room, top + 0.13 * pitch)
    ax.set_axis_off()
    return Strip(postures=form, travels=travels, centers=tuple(centers), panels=len(form))


def form_strip_figure(
    robot,
    form: Sequence[int],
    travels: Sequence[float],
    *,
    view: str | None = None,
    unit: str = "mm",
    title: str | None = None,
):
    """A figure sized for :func:`draw_form_strip` (about 1.9 inches per posture)."""
    from qlab.analysis.style import new_figure

    n = len(tuple(form))
    spec = _spec(robot)
    v = default_view(spec) if view is None else view
    width = max(3.0, 1.9 * n + 0.4)
    fig, ax = new_figure(width, 2.0)
    draw_form_strip(spec, form, travels, ax, view=v, unit=unit)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    lines = textwrap.wrap(title, width=max(20, int(width * 13))) if title else []
    fig.set_size_inches(width, width * (y1 - y0) / (x1 - x0) + 0.2 + 0.2 * len(lines))
    if lines:
        ax.set_title("\n".join(lines), fontsize=9)
    return fig
