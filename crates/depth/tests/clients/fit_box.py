"""An independent fit of a brick to a depth frame's points: SciPy's least squares with a Huber
loss over the brick's x, y, z and yaw, each point's residual its signed distance to the
cuboid's surface, a point nearer the work surface's plane (y = 0) than to the cuboid counting
as the surface's. Reads the points and the seed as JSON on stdin; writes the pose as JSON."""

import json
import sys

import numpy as np
from scipy.optimize import least_squares


def box_distance(points, pose, size):
    """Signed distance of each point to the surface of the brick at `pose` (x, y, z of its
    bottom face's centre, yaw about +y), and whether the surface's plane explains it better."""
    x, y, z, yaw = pose
    half = np.asarray(size) / 2.0
    rel = points - np.array([x, y + half[1], z])
    c, s = np.cos(yaw), np.sin(yaw)
    # Into the brick's frame: rotate by -yaw about +y.
    local = np.stack([c * rel[:, 0] - s * rel[:, 2], rel[:, 1], s * rel[:, 0] + c * rel[:, 2]], axis=1)
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0.0)
    d = outside + inside
    explained_by_surface = np.abs(points[:, 1]) < np.abs(d)
    return np.where(explained_by_surface, 0.0, d)


def main():
    job = json.load(sys.stdin)
    points = np.asarray(job["points"], dtype=float)
    fit = least_squares(
        lambda p: box_distance(points, p, job["size_m"]),
        np.asarray(job["seed"], dtype=float),
        loss="huber",
        f_scale=job["huber_m"],
        x_scale=[0.01, 0.01, 0.01, 0.02],
        diff_step=1e-6,
    )
    def cost(p):
        r = box_distance(points, p, job["size_m"]) / job["huber_m"]
        z = r * r
        return float(np.sum(np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0)))

    out = {"pose": fit.x.tolist(), "success": bool(fit.success), "cost": cost(fit.x)}
    if "compare" in job:
        out["compare_cost"] = cost(np.asarray(job["compare"], dtype=float))
    json.dump(out, sys.stdout)


main()
