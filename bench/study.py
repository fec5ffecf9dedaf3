"""Benchmark: the full paper study, and batch inverse kinematics against a per-pose loop.

1. Wall time of the seed paper's study as ``lvdtctl study paper`` runs it: 4 rows (Tables
   4-5) x 20 trials x 50 poses, including data generation (IK of the real HA06), the
   identification and the 30 validation poses per trial. Target: under 60 s on a 2-core
   machine.
2. 1,000 IK solves of the HA06 tool point (position + a desired orientation, the way the
   simulator places the tool about a fixture point) in one batch call of ``calib.ik.solve_ik``,
   against a Python loop calling the same solver one pose at a time, in the same run; the
   ratio is the speed-up of the batch. Both must reach every target to 1e-9 mm.

    .venv/bin/python bench/study.py [--trials 20] [--poses 50] [--ik-poses 1000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calib import study
from calib.ik import solve_ik
from calib.kinematics import forward_frames, forward_points
from calib.robot_model import ha06_real
from calib.simulate import HA06_REFERENCE_DEG, random_rotations

TARGET_STUDY_S = 60.0


def bench_study(trials: int, poses: int) -> float:
    settings = study.StudySettings(n_trials=trials, n_poses=poses)
    start = time.perf_counter()
    results = study.run_paper_study(settings)
    elapsed = time.perf_counter() - start
    for r in results:
        print(
            f"    {r.setup.label:<19} sigma {r.setup.sigma_mm:.3f}: validation mean "
            f"{r.mean('val_mean_mm'):.4f} +- {r.std('val_mean_mm'):.4f} mm "
            f"(paper {r.paper.table5_mean_mm:.4f})"
        )
    return elapsed


def ik_problem(n: int, seed: int = 0):
    """Targets and orientations of ``n`` tool poses turned up to 30 deg about a fixture."""
    real = ha06_real()
    rng = np.random.default_rng(seed)
    q_ref = np.radians(HA06_REFERENCE_DEG)
    reference = forward_frames(real, q_ref[None, :])[0, -1, :3, :3]
    rotations = random_rotations(rng, n, 30.0) @ reference
    # Targets reachable by construction: the tool points of configurations near the reference.
    q_true = q_ref + rng.uniform(-0.4, 0.4, (n, q_ref.size))
    targets = forward_points(real, q_true)
    return real, targets, rotations, q_ref


def bench_ik(n: int, repeat: int) -> tuple[float, float]:
    real, targets, rotations, q_ref = ik_problem(n)
    batch_times, loop_times = [], []
    for _ in range(repeat):
        start = time.perf_counter()
        batch = solve_ik(real, targets, q_seed_rad=q_ref, target_rotation=rotations)
        batch_times.append(time.perf_counter() - start)
        start = time.perf_counter()
        loop_ok = [
            solve_ik(
                real, targets[i : i + 1], q_seed_rad=q_ref, target_rotation=rotations[i]
            ).all_ok
            for i in range(n)
        ]
        loop_times.append(time.perf_counter() - start)
    reached = np.linalg.norm(forward_points(real, batch.q_rad) - targets, axis=1)
    print(
        f"    batch: {batch.ok.sum()}/{n} solved, worst tool-point error {reached.max():.1e} mm; "
        f"loop: {sum(loop_ok)}/{n} solved"
    )
    return min(batch_times), min(loop_times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--poses", type=int, default=50)
    parser.add_argument("--ik-poses", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3, help="IK timing: best of N runs")
    args = parser.parse_args()

    print(f"paper study: 4 rows x {args.trials} trials x {args.poses} poses (with data generation)")
    elapsed = bench_study(args.trials, args.poses)
    verdict = "meets" if elapsed < TARGET_STUDY_S else "MISSES"
    print(f"  wall time {elapsed:.2f} s ({verdict} the {TARGET_STUDY_S:.0f} s target)")

    print(
        f"inverse kinematics: {args.ik_poses} poses (position + orientation), best of {args.repeat}"
    )
    batch_s, loop_s = bench_ik(args.ik_poses, args.repeat)
    print(
        f"  batch {batch_s * 1e3:.1f} ms, per-pose loop {loop_s * 1e3:.1f} ms, "
        f"ratio {loop_s / batch_s:.1f}x"
    )


if __name__ == "__main__":
    main()
