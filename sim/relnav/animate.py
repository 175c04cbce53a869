"""``relnav animate DIR``: a 3D animation of a run (the paper's appendix B visualisation).

Two panels side by side, both seen from behind the camera: on the left the true attitude,
on the right the estimated one (UKF solid, MEKF wire), each a SPHERES-sized box with its
body axes and fiducial markers, drawn at the position where the target is. Written as a
GIF (Pillow, always available) or MP4 (ffmpeg from ``imageio-ffmpeg``) by file extension.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402

from relnav.quat import rotation_matrix  # noqa: E402

_log = logging.getLogger(__name__)

#: SPHERES is roughly a 0.2 m cube-like polyhedron; a box of that size stands in for it.
HALF_SIZE_M = 0.1


def _box_edges(h: float) -> np.ndarray:
    c = np.array([[sx, sy, sz] for sx in (-h, h) for sy in (-h, h) for sz in (-h, h)])
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(c[i] != c[j]) == 1]
    return np.array([[c[i], c[j]] for i, j in edges])  # (12, 2, 3)


def animate(
    t_s: np.ndarray,
    r_true_m: np.ndarray,
    q_true: np.ndarray,
    estimates: dict[str, tuple[np.ndarray, np.ndarray]],
    out_path: Path,
    *,
    fiducials_body_m: np.ndarray | None = None,
    fps: int = 15,
    max_frames: int = 150,
    progress: bool = False,
) -> Path:
    """Write the animation to ``out_path`` (``.gif`` or ``.mp4``) and return it.

    ``estimates`` maps a filter name to its ``(r_m (N, 3), q (N, 4))``; ``progress``: a
    bar of the frames rendered on stderr (and a log line every 10 %).
    """
    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"{out_path}: the animation must be a .gif or .mp4 file")
    for name, v in (("fps", fps), ("max_frames", max_frames)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} = {v!r}: expected an integer >= 1")
    n = len(t_s)
    frames = np.unique(np.linspace(0, n - 1, min(n, max_frames)).astype(int))
    edges = _box_edges(HALF_SIZE_M)
    axes_body = np.eye(3) * 1.6 * HALF_SIZE_M
    fid = np.zeros((0, 3)) if fiducials_body_m is None else np.asarray(fiducials_body_m, float)

    fig = plt.figure(figsize=(10, 5))
    ax_t = fig.add_subplot(1, 2, 1, projection="3d")
    ax_e = fig.add_subplot(1, 2, 2, projection="3d")
    span = float(np.max(np.abs(r_true_m))) + 2 * HALF_SIZE_M
    styles = {"ukf": ("tab:blue", "-", 1.4), "mekf": ("tab:red", "--", 0.9)}

    def draw(ax: Any, r: np.ndarray, rot: np.ndarray, color: str, ls: str, lw: float, label: str) -> None:
        seg = edges @ rot.T + r
        for k, s in enumerate(seg):
            ax.plot(s[:, 0], s[:, 1], s[:, 2], ls, color=color, lw=lw, label=label if k == 0 else None)
        for a, c in zip(axes_body, ("r", "g", "b")):
            e = rot @ a
            ax.plot([r[0], r[0] + e[0]], [r[1], r[1] + e[1]], [r[2], r[2] + e[2]], color=c, lw=lw)
        if len(fid):
            p = fid @ rot.T + r
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=6, color=color)

    def setup(ax: Any, title: str) -> None:
        ax.cla()
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-span, span)
        ax.set_ylim(-span, span)
        ax.set_zlim(-span, span)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        # the camera sits at the observer origin looking along +x
        ax.scatter([0], [0], [0], marker="^", s=40, color="k", label="camera")
        ax.view_init(elev=20, azim=-160)

    rot_true = rotation_matrix(q_true / np.linalg.norm(q_true, axis=-1, keepdims=True))
    rot_est = {k: rotation_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True)) for k, (_, q) in estimates.items()}

    def frame(i: int) -> list[Any]:
        k = frames[i]
        setup(ax_t, f"truth, t = {t_s[k]:.2f} s")
        draw(ax_t, r_true_m[k], rot_true[k], "k", "-", 1.4, "truth")
        setup(ax_e, f"estimates, t = {t_s[k]:.2f} s")
        for name, (r, _) in estimates.items():
            color, ls, lw = styles.get(name, ("tab:gray", "-", 1.0))
            draw(ax_e, r[k], rot_est[name][k], color, ls, lw, name.upper())
        ax_t.legend(loc="upper left", fontsize=7)
        ax_e.legend(loc="upper left", fontsize=7)
        return []

    anim = animation.FuncAnimation(fig, frame, frames=len(frames), blit=False)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.stem}.tmp{out_path.suffix}")
    if out_path.suffix.lower() == ".gif":
        writer: animation.AbstractMovieWriter = animation.PillowWriter(fps=fps)
    else:
        import imageio_ffmpeg

        matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        writer = animation.FFMpegWriter(fps=fps, codec="libx264")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(frames), unit="frame", desc="animation", mininterval=0.5, dynamic_ncols=True)

    def rendered(i: int, total: int) -> None:
        if bar is not None:
            bar.update(1)
        if total >= 10 and (i + 1) % max(1, total // 10) == 0:
            _log.info(f"animation: {i + 1}/{total} frames")

    try:
        anim.save(str(tmp), writer=writer, dpi=80, progress_callback=rendered)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
        if bar is not None:
            bar.close()
    tmp.replace(out_path)
    return out_path
