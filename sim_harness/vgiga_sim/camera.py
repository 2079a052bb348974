"""Pinhole camera, depth rendering with PyBullet's CPU renderer, and the standard views
(docs/simulation.md, 'Cameras and views').

Extrinsics are T_cam_world (`Transform`): camera axes +z forward (viewing direction),
+x right, +y down. Depth images are metric z-depth in metres, float32 (H, W); pixels
that see nothing read ~`FAR` (2.0 m) and are treated as invalid by TSDF fusion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from vgiga_proto import grid
from vgiga_sim.transform import Transform, look_at

NEAR = 0.1  # m
FAR = 2.0  # m


@dataclass(frozen=True)
class CameraIntrinsic:
    """Pinhole intrinsics in pixels; the default is the VGN/GIGA camera (640x480, f=540)."""

    width: int = 640
    height: int = 480
    fx: float = 540.0
    fy: float = 540.0
    cx: float = 320.0
    cy: float = 240.0

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the standard name of the matrix)
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """{"width", "height", "K": row-major 9 values}, as VGN's setup.json."""
        return {"width": self.width, "height": self.height, "K": self.K.flatten().tolist()}


def projection_matrix(intr: CameraIntrinsic, near: float = NEAR, far: float = FAR
                      ) -> list[float]:
    """OpenGL projection (column-major 16 floats) equivalent to the pinhole `intr`.

    A perspective matrix written with the intrinsics, followed by an orthographic map of
    the image window x [near, far] to clip space (image row 0 is the top)."""
    persp = np.array([
        [intr.fx, 0.0, -intr.cx, 0.0],
        [0.0, intr.fy, -intr.cy, 0.0],
        [0.0, 0.0, near + far, near * far],
        [0.0, 0.0, -1.0, 0.0],
    ])
    # TinyRenderer samples image row r at pinhole row coordinate r + 1 (columns at c):
    # shifting the ortho window by one row makes pixel (r, c) the ray through
    # ((c - cx) / fx, (r - cy) / fy, 1), the convention Open3D fuses with.
    left, right, bottom, top = 0.0, float(intr.width), float(intr.height) - 1.0, -1.0
    ortho = np.array([
        [2 / (right - left), 0, 0, -(right + left) / (right - left)],
        [0, 2 / (top - bottom), 0, -(top + bottom) / (top - bottom)],
        [0, 0, -2 / (far - near), -(far + near) / (far - near)],
        [0, 0, 0, 1],
    ])
    return (ortho @ persp).flatten(order="F").tolist()


def view_matrix(extrinsic: Transform) -> list[float]:
    """OpenGL view matrix (column-major) of T_cam_world: OpenGL cameras look along -z,
    so the z row flips; the y flip is in `projection_matrix`."""
    m = extrinsic.as_matrix()
    m[2, :] *= -1
    return m.flatten(order="F").tolist()


def render(client: object, intr: CameraIntrinsic, extrinsic: Transform, *,
           rgb: bool = False, near: float = NEAR, far: float = FAR
           ) -> tuple[np.ndarray, np.ndarray | None]:
    """Render (depth (H, W) float32 metres, rgb (H, W, 3) uint8 or None) with
    ER_TINY_RENDERER from camera pose `extrinsic` (T_cam_world)."""
    _, _, color, zbuf, _ = client.getCameraImage(
        intr.width, intr.height,
        viewMatrix=view_matrix(extrinsic),
        projectionMatrix=projection_matrix(intr, near, far),
        renderer=pybullet.ER_TINY_RENDERER,
        flags=pybullet.ER_NO_SEGMENTATION_MASK,
    )
    zbuf = np.asarray(zbuf, dtype=np.float64).reshape(intr.height, intr.width)
    depth = (far * near / (far - (far - near) * zbuf)).astype(np.float32)
    image = None
    if rgb:
        image = np.asarray(color, dtype=np.uint8).reshape(intr.height, intr.width, 4)[..., :3]
    return depth, image


def camera_on_sphere(origin: np.ndarray, r: float, theta: float, phi: float) -> Transform:
    """Extrinsic T_cam_world of a camera on the sphere of radius `r` (m) around `origin`,
    at polar angle `theta` from +z and azimuth `phi` (rad), looking at `origin`, up +z."""
    origin = np.asarray(origin, dtype=np.float64)
    eye = origin + r * np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                                 np.cos(theta)])
    if abs(np.sin(theta)) < 1e-6:
        # Straight down: +z as "up" is degenerate; use +y so the image stays defined.
        return look_at(eye, origin, np.array([0.0, 1.0, 0.0]))
    return look_at(eye, origin, np.array([0.0, 0.0, 1.0]))


SIDE_VIEW_ORIGIN = np.array([grid.SIZE / 2, grid.SIZE / 2, grid.SIZE / 3])
CIRCLE_ORIGIN = np.array([grid.SIZE / 2, grid.SIZE / 2, 0.0])


def eval_side_view() -> Transform:
    """GIGA's single evaluation side view (simulation.md): r = 0.6 m, theta = pi/3,
    phi = -pi/2 around (0.15, 0.15, 0.10); eye at (0.15, -0.37, 0.40)."""
    return camera_on_sphere(SIDE_VIEW_ORIGIN, 2 * grid.SIZE, np.pi / 3, -np.pi / 2)


def eval_circle_views(n: int = 6) -> list[Transform]:
    """VGN's evaluation views: `n` cameras on the theta = pi/6, r = 0.6 m circle."""
    return [camera_on_sphere(CIRCLE_ORIGIN, 2 * grid.SIZE, np.pi / 6, 2 * np.pi * k / n)
            for k in range(n)]


def datagen_views(rng: np.random.Generator, n: int = 6) -> list[Transform]:
    """`n` random data-generation views (simulation.md): r ~ U(0.48, 0.72) m,
    theta ~ U(0, pi/4), phi ~ U(0, 2 pi), around (0.15, 0.15, 0)."""
    views = []
    for _ in range(n):
        r = rng.uniform(1.6, 2.4) * grid.SIZE
        theta = rng.uniform(0.0, np.pi / 4)
        phi = rng.uniform(0.0, 2 * np.pi)
        views.append(camera_on_sphere(CIRCLE_ORIGIN, r, theta, phi))
    return views


def random_side_view(rng: np.random.Generator) -> Transform:
    """GIGA's randomised side view (`--random`, simulation.md) with the intended lower
    azimuth bound -5 pi / 8: r ~ U(0.48, 0.72), theta ~ U(pi/4, 5 pi/12),
    phi ~ U(-5 pi/8, -3 pi/8)."""
    r = rng.uniform(1.6, 2.4) * grid.SIZE
    theta = rng.uniform(np.pi / 4, 5 * np.pi / 12)
    phi = rng.uniform(-5 * np.pi / 8, -3 * np.pi / 8)
    return camera_on_sphere(SIDE_VIEW_ORIGIN, r, theta, phi)


# Observation views beyond the training side view, for `--view`: the cap of the
# any-view protocols that later work evaluates GIGA-style models with (one camera
# anywhere above the workspace, looking at it). The cap is centred on the side view's
# target (0.15, 0.15, 0.10): r ~ U(0.48, 0.72) m (the data-generation range), polar angle
# theta ~ U(0, pi/3) from +z (straight above down to 30 degrees of elevation, the side
# view's), azimuth phi ~ U(0, 2 pi). The side view lies on the cap's rim.
VIEW_KINDS = ("side", "random", "multi")
CAP_THETA_MAX = np.pi / 3
MULTI_VIEWS = 3


def random_cap_view(rng: np.random.Generator, phi: float | None = None) -> Transform:
    """One camera on the cap above the workspace (above), looking at its centre."""
    r = rng.uniform(1.6, 2.4) * grid.SIZE
    theta = rng.uniform(0.0, CAP_THETA_MAX)
    phi = rng.uniform(0.0, 2 * np.pi) if phi is None else phi
    return camera_on_sphere(SIDE_VIEW_ORIGIN, r, theta, phi)


def observation_views(kind: str, rng: np.random.Generator) -> list[Transform]:
    """The views one observation fuses: `side` (GIGA's evaluation side view, what the
    shipped models were trained on), `random` (one cap view) or `multi` (MULTI_VIEWS
    cap views at evenly spaced azimuths from a random start)."""
    if kind == "side":
        return [eval_side_view()]
    if kind == "random":
        return [random_cap_view(rng)]
    if kind == "multi":
        start = rng.uniform(0.0, 2 * np.pi)
        return [random_cap_view(rng, start + 2 * np.pi * k / MULTI_VIEWS)
                for k in range(MULTI_VIEWS)]
    raise ValueError(f"unknown view {kind!r}; known: {', '.join(VIEW_KINDS)}")
