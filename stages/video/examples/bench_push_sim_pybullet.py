"""The peer of bench_push_sim.rs: pybullet (DIRECT, one process, one core) simulating a KUKA iiwa
arm and 3 objects on a table, rendering each frame at 64x64 with its TinyRenderer from above.

python3 bench_push_sim_pybullet.py [--frames N] [--substeps S] [--dt DT]

Prints one JSON object: frames per second (wall and CPU) of the whole loop (physics +
rendering), and of the rendering alone. Same frame rate and physics step as push_sim (10 substeps of 0.01 s a frame).
"""
import argparse
import importlib.metadata
import json
import time

import numpy as np
import pybullet as p
import pybullet_data


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--resolution", type=int, default=64)
    args = ap.parse_args()

    p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath())
    p.setGravity(0, 0, -9.81)
    p.setTimeStep(args.dt)
    p.loadURDF("plane.urdf")
    table = p.loadURDF("table/table.urdf", [0.5, 0, -0.625])
    kuka = p.loadURDF("kuka_iiwa/model.urdf", [0, 0, 0], useFixedBase=True)
    objects = [
        p.loadURDF("cube_small.urdf", [0.55, 0.1, 0.05]),
        p.loadURDF("sphere_small.urdf", [0.6, -0.1, 0.05]),
        p.loadURDF("duck_vhacd.urdf", [0.45, 0.0, 0.05], globalScaling=0.8),
    ]
    n_joints = p.getNumJoints(kuka)
    view = p.computeViewMatrix([0.5, 0, 1.2], [0.5, 0, 0], [1, 0, 0])
    proj = p.computeProjectionMatrixFOV(50, 1.0, 0.1, 3.0)
    rng = np.random.default_rng(0)
    res = args.resolution

    def frame(render=True):
        target = [0.5 + rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 0.05]
        joints = p.calculateInverseKinematics(kuka, n_joints - 1, target)
        p.setJointMotorControlArray(kuka, list(range(n_joints)), p.POSITION_CONTROL, joints)
        for _ in range(args.substeps):
            p.stepSimulation()
        if render:
            _, _, rgb, _, _ = p.getCameraImage(res, res, view, proj, renderer=p.ER_TINY_RENDERER)
            return np.asarray(rgb, dtype=np.uint8).reshape(res, res, 4)[:, :, :3]
        return None

    for _ in range(20):
        frame()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.frames):
        img = frame()
    total, total_cpu = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.frames):
        p.getCameraImage(res, res, view, proj, renderer=p.ER_TINY_RENDERER)
    render, render_cpu = time.perf_counter() - t0, time.process_time() - c0
    assert img.shape == (res, res, 3)
    print(json.dumps({
        "impl": "pybullet-tinyrenderer",
        "pybullet": p.getAPIVersion(),
        "pybullet_version": importlib.metadata.version("pybullet"),
        "objects": len(objects),
        "links": n_joints,
        "resolution": res,
        "substeps": args.substeps,
        "dt": args.dt,
        "frames": args.frames,
        "frames_per_s": args.frames / total,
        "frames_per_cpu_s": args.frames / total_cpu,
        "render_frames_per_s": args.frames / render,
        "render_frames_per_cpu_s": args.frames / render_cpu,
        "table": table >= 0,
    }))


if __name__ == "__main__":
    main()
