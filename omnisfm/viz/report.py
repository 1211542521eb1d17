"""Calibration report figures (PNG, matplotlib), read from a calibration result.

`write_calibration_report(folder, result, correspondences)` writes:
  residuals.png        residual vectors (magnified) over the image, coloured by image
  residual_radius.png  residual magnitude against the distance from the principal point
  rms_per_image.png    RMS per image
  ray_error.png        angle between each measured pixel's ray and the ray to its target point
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from calib.camera.sphere import angle_between_deg
from calib.io.atomic import atomic_path


def _save(fig, path: Path) -> None:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)


def write_calibration_report(folder, result, correspondences) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cam = result.camera
    groups = correspondences.by_image()
    data = {}
    for name, idx in groups.items():
        im = result.images[name]
        px = correspondences.pixels[idx]
        proj, _ = cam.project_world(correspondences.points[idx], im.R_cam_from_world, im.t_cam_from_world)
        rays, ok = cam.unproject(px)
        to_pt = correspondences.points[idx] @ im.R_cam_from_world.T + im.t_cam_from_world
        ang = np.full(len(idx), np.nan)
        ang[ok] = angle_between_deg(rays[ok], to_pt[ok])
        data[name] = (px, proj - px, ang)
    paths = []
    fig, ax = plt.subplots(figsize=(7, 7 * cam.height / cam.width))
    scale = 0.1 * max(cam.width, cam.height) / max(max(np.abs(r).max() for _, r, _ in data.values()), 1e-9)
    for k, (name, (px, r, _)) in enumerate(data.items()):
        ax.quiver(px[:, 0], px[:, 1], r[:, 0] * scale, r[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
                  width=0.002, label=str(name), color=f"C{k % 10}")
    ax.set_xlim(-0.5, cam.width - 0.5)
    ax.set_ylim(cam.height - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(f"residuals x{scale:.0f} (RMS {result.rms_px:.3f} px)", fontsize=9)
    if len(data) <= 12:
        ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    _save(fig, folder / "residuals.png")
    paths.append(folder / "residuals.png")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, (px, r, _) in data.items():
        ax.plot(np.hypot(px[:, 0] - cam.cx, px[:, 1] - cam.cy), np.linalg.norm(r, axis=1), ".", ms=3, label=str(name))
    ax.set_xlabel("distance from the principal point (px)")
    ax.set_ylabel("|residual| (px)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, folder / "residual_radius.png")
    paths.append(folder / "residual_radius.png")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(max(4, 0.4 * len(data) + 2), 3.5))
    names = list(data)
    ax.bar(range(len(names)), [result.images[n].rms_px for n in names])
    ax.set_xticks(range(len(names)), names, rotation=60, fontsize=6, ha="right")
    ax.set_ylabel("RMS (px)")
    fig.tight_layout()
    _save(fig, folder / "rms_per_image.png")
    paths.append(folder / "rms_per_image.png")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 7 * cam.height / cam.width))
    allpx = np.vstack([d[0] for d in data.values()])
    allang = np.concatenate([d[2] for d in data.values()])
    sc = ax.scatter(allpx[:, 0], allpx[:, 1], c=allang, s=8, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="ray-angle error (deg)")
    ax.set_xlim(-0.5, cam.width - 0.5)
    ax.set_ylim(cam.height - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(f"ray-angle error: median {np.nanmedian(allang):.4f} deg", fontsize=9)
    fig.tight_layout()
    _save(fig, folder / "ray_error.png")
    paths.append(folder / "ray_error.png")
    plt.close(fig)
    return paths
