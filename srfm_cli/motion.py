"""Pictures of the motion from a stored run: the robot's geometry at a recorded sample (the base
as a box, each link along its deflected shape from the mode shapes, hub, payload, the captured
object), a strobe of a few instants, and an animation (GIF, or MP4 where ffmpeg is present).

Everything is drawn from the store alone: the recorded coordinates and the run's resolved
configuration (the robot's dimensions, the object and its velocity before the capture).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import OutputError, StoreError
from .files import make_folder, write_whole
from .model.robot import Model, coordinate_names
from .params import ImpactParams, RobotParams
from .store import StudyStore


@dataclass(frozen=True)
class Pose:
    """What is drawn at one instant [m]: base centre and its corners, joint o2, both links as
    polylines, hub, payload, and the object's centre (None when there is no object)."""

    base: np.ndarray
    corners: np.ndarray
    joint: np.ndarray
    link1: np.ndarray
    link2: np.ndarray
    hub: np.ndarray
    payload: np.ndarray
    obj: np.ndarray | None


@dataclass
class Scene:
    """A stored run's samples and what is needed to draw them."""

    t: np.ndarray
    q: np.ndarray  # [samples x n]
    desired: np.ndarray  # desired end-effector path [samples x 2]
    model: Model
    impact: ImpactParams
    exaggerate: float
    capture_point: np.ndarray | None  # the end-effector at the impact instant

    @classmethod
    def from_store(cls, store: StudyStore, run_id: str, exaggerate: float = 1.0) -> Scene:
        if not (math.isfinite(exaggerate) and exaggerate > 0):
            raise StoreError(f"exaggerate: expected a positive factor, got {exaggerate!r}")
        row = store.run_row(run_id)
        cfg = json.loads(row["config_json"])
        robot = RobotParams(**{k: v for k, v in cfg["robot"].items()})
        imp = cfg["impact"]
        impact = ImpactParams(**{**imp, "velocity": tuple(imp["velocity"])})
        names = list(coordinate_names(robot.modes))
        data = store.timeseries_arrays(run_id, ["t", *names, "xe", "ye", "xe_d", "ye_d"])
        t = data["t"]
        q = np.column_stack([data[c] for c in names])
        capture = None
        if impact.enabled and len(t) and t[-1] >= impact.t:
            i = int(np.argmin(np.abs(t - impact.t)))
            capture = np.array([data["xe"][i], data["ye"][i]])
        return cls(t, q, np.column_stack([data["xe_d"], data["ye_d"]]), Model(robot.scaled(cfg["delta"])), impact,
                   exaggerate, capture)

    def index(self, t: float) -> int:
        """The recorded sample nearest t."""
        return int(np.argmin(np.abs(self.t - t)))

    def pose(self, i: int) -> Pose:
        q = self.q[i].copy()
        q[5:] *= self.exaggerate
        pts = self.model.body_points(q, samples=41)
        r = self.model.robot
        th = q[2]
        half = r.Lb  # the base drawn as a square with joint o2 on its edge (mount angle alpha)
        c, s = math.cos(th), math.sin(th)
        box = np.array([[-half, -half], [half, -half], [half, half], [-half, half], [-half, -half]])
        corners = pts["base"] + box @ np.array([[c, s], [-s, c]])
        obj = None
        if self.capture_point is not None:
            ti = self.t[i]
            if ti < self.impact.t:  # flying towards the capture point with its velocity
                obj = self.capture_point + np.asarray(self.impact.velocity) * (ti - self.impact.t)
            else:  # carried by the payload
                obj = pts["end_effector"]
        return Pose(pts["base"], corners, pts["joint"], pts["link1"], pts["link2"], pts["hub"], pts["end_effector"], obj)

    def instants(self) -> list[int]:
        """Samples to strobe: the start, the impact, the end of the blackout, the middle of what
        follows and the end."""
        t0, t1 = self.t[0], self.t[-1]
        marks = [t0]
        if self.capture_point is not None:
            resume = min(self.impact.t + self.impact.duration, t1)
            marks += [self.impact.t, resume, 0.5 * (resume + t1)]
        else:
            marks += [t0 + (t1 - t0) / 3, t0 + 2 * (t1 - t0) / 3]
        marks.append(t1)
        return list(dict.fromkeys(self.index(m) for m in marks))


def _draw_pose(ax, pose: Pose, alpha: float, color="k", label_time=None):
    ax.plot(pose.corners[:, 0], pose.corners[:, 1], color=color, lw=1.0, alpha=alpha)
    ax.plot(pose.link1[:, 0], pose.link1[:, 1], color="tab:blue", lw=2.0, alpha=alpha, solid_capstyle="round")
    ax.plot(pose.link2[:, 0], pose.link2[:, 1], color="tab:green", lw=2.0, alpha=alpha, solid_capstyle="round")
    ax.plot(*pose.joint, "o", color=color, ms=3, alpha=alpha)
    ax.plot(*pose.hub, "o", color="tab:purple", ms=6, alpha=alpha)
    ax.plot(*pose.payload, "s", color="tab:brown", ms=4, alpha=alpha)
    if pose.obj is not None:
        ax.plot(*pose.obj, "o", color="tab:red", ms=7, alpha=alpha, mfc="none" if alpha < 1 else "tab:red")
    if label_time is not None:
        ax.annotate(f"{label_time:.1f} s", pose.payload, fontsize=6, xytext=(4, -8), textcoords="offset points",
                    alpha=alpha)


def draw_strobe(ax, scene: Scene) -> list[Pose]:
    """The robot at :meth:`Scene.instants` on one axis (later instants darker), the desired and
    the actual end-effector path; returns the poses drawn."""
    idx = scene.instants()
    poses = []
    ax.plot(scene.desired[:, 0], scene.desired[:, 1], color="0.5", ls="--", lw=1.0, label="desired end-effector path")
    tips = np.array([scene.pose(i).payload for i in range(0, len(scene.t), max(1, len(scene.t) // 400))])
    ax.plot(tips[:, 0], tips[:, 1], color="tab:brown", lw=0.6, alpha=0.6, label="actual end-effector path")
    for k, i in enumerate(idx):
        pose = scene.pose(i)
        _draw_pose(ax, pose, alpha=0.25 + 0.75 * (k + 1) / len(idx), label_time=scene.t[i])
        poses.append(pose)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.legend(fontsize=6, loc="lower left")
    return poses


def animate(store: StudyStore, run_id: str, out: Path, exaggerate: float = 1.0, fps: int = 20,
            speed: float = 1.0) -> Path:
    """Write an animation of a stored run: GIF (Pillow) or, for an ``.mp4`` name, MP4 (ffmpeg).
    ``speed``: simulated seconds per second of the animation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    if out.suffix.lower() not in (".gif", ".mp4"):
        raise StoreError(f"{out}: expected a .gif or .mp4 file name")
    if out.suffix.lower() == ".mp4" and shutil.which("ffmpeg") is None:
        raise StoreError(f"{out}: writing MP4 needs ffmpeg on the PATH (a .gif name needs nothing more)")
    if not (fps >= 1 and speed > 0):
        raise StoreError(f"expected --fps >= 1 and --speed > 0, got {fps} and {speed}")
    scene = Scene.from_store(store, run_id, exaggerate=exaggerate)
    times = np.arange(scene.t[0], scene.t[-1] + 1e-9, speed / fps)
    frames = [scene.index(t) for t in times]
    every = [scene.pose(i) for i in range(0, len(scene.t), max(1, len(scene.t) // 200))]
    pts = np.vstack([np.vstack([p.corners, p.link1, p.link2]) for p in every] + [scene.desired])
    lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
    make_folder(out.parent)
    fig, ax = plt.subplots(figsize=(6.4, 5.4))

    def draw(i):
        ax.clear()
        ax.plot(scene.desired[:, 0], scene.desired[:, 1], color="0.6", ls="--", lw=1.0)
        _draw_pose(ax, scene.pose(i), alpha=1.0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        text = f"t = {scene.t[i]:5.2f} s   run {run_id}"
        text += f"   deflections x {exaggerate:g}" if exaggerate != 1 else "   deflections to scale"
        if scene.capture_point is not None and scene.impact.t <= scene.t[i] < scene.impact.t + scene.impact.duration:
            text += "   (control blackout)"
        ax.set_title(text, fontsize=8)
        ax.set(xlabel="x [m]", ylabel="y [m]")

    anim = animation.FuncAnimation(fig, draw, frames=frames)
    writer = animation.PillowWriter(fps=fps) if out.suffix.lower() == ".gif" else animation.FFMpegWriter(fps=fps)
    # matplotlib logs ffmpeg's whole stderr as a warning before it raises: the error's one line
    # below says what matters, its last line
    log = logging.getLogger("matplotlib.animation")
    level = log.level
    log.setLevel(logging.ERROR)
    try:  # (whole or not at all: a full disk leaves no torn animation, OutputError names it)
        write_whole(out, lambda tmp: anim.save(tmp, writer=writer, dpi=90))
    except subprocess.CalledProcessError as exc:  # ffmpeg's own failure (matplotlib raises it at the end)
        said = exc.stderr or ""
        said = (said.decode(errors="replace") if isinstance(said, bytes) else str(said)).strip().splitlines()
        raise OutputError(f"{out}: ffmpeg could not write the animation (exit {exc.returncode}"
                          + (f": {said[-1].strip()}" if said else "") + ")") from None
    finally:
        log.setLevel(level)
        plt.close(fig)
    return out
