"""ATE alignments named as evo names them, with evo's numbers: none (default of ``hslam eval``),
``--align-origin`` (first poses made equal) and ``--align`` (rigid, Umeyama without scale);
``report.json`` keys ``rmse_unaligned`` / ``rmse_origin_aligned`` / ``rmse_aligned`` agree with
``hslam eval`` on the same files. The reference here is written apart from hslam: SE(3)
matrices and an SVD, as evo computes them (``evo.core.geometry.umeyama_alignment``,
``PoseTrajectory3D.align_origin``, APE translation part)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hslam import se2
from hslam.cli import main
from hslam.eval.metrics import ate
from hslam.io.trajectory import read_tum, write_tum
from hslam.types import Trajectory


def _se3(poses: np.ndarray) -> np.ndarray:
    """(n, 4, 4) homogeneous matrices of planar poses (x, y, theta)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3] = poses[:, 0], poses[:, 1]
    return T


def _rmse(est: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :3, 3] - ref[:, :3, 3]) ** 2, axis=1))))


def reference_ape(est: np.ndarray, ref: np.ndarray, how: str) -> float:
    """APE translation RMSE of (n, 3) planar poses, the way evo does it in 3D."""
    E, R = _se3(est), _se3(ref)
    if how == "origin":
        E = (R[0] @ np.linalg.inv(E[0]))[None] @ E
    elif how == "rigid":
        x, y = E[:, :3, 3].T, R[:, :3, 3].T                  # 3 x n
        mx, my = x.mean(axis=1, keepdims=True), y.mean(axis=1, keepdims=True)
        U, _, Vt = np.linalg.svd((y - my) @ (x - mx).T / x.shape[1])
        S = np.eye(3)
        if np.linalg.det(U) * np.linalg.det(Vt) < 0:
            S[2, 2] = -1.0
        rot = U @ S @ Vt
        A = np.eye(4)
        A[:3, :3], A[:3, 3] = rot, (my - rot @ mx).ravel()
        E = A[None] @ E
    return _rmse(E, R)


def planted(n=400, seed=0):
    """A ground truth, and an estimate of it in another frame with drift and noise."""
    rng = np.random.default_rng(seed)
    gt = [np.array([3.0, -1.0, 0.4])]
    for _ in range(n - 1):
        gt.append(se2.compose(gt[-1], [rng.uniform(0.05, 0.3), 0.0, rng.normal(0, 0.15)]))
    gt = np.array(gt)
    drift = np.cumsum(rng.normal(0, [0.01, 0.01, 0.002], (n, 3)), axis=0)
    est = se2.compose(np.array([-7.0, 4.0, 2.0]), gt + drift + rng.normal(0, 0.02, (n, 3)))
    stamps = 50.0 + 0.2 * np.arange(n)
    return Trajectory(stamps, est), Trajectory(stamps, gt)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ate_equals_evo_for_each_alignment(seed):
    est, gt = planted(seed=seed)
    none = ate(est, gt, align=False)
    origin = ate(est, gt, align=False, align_origin=True)
    rigid = ate(est, gt, align=True)
    assert (none.alignment, origin.alignment, rigid.alignment) == ("none", "origin", "rigid")
    for r, how in ((none, "none"), (origin, "origin"), (rigid, "rigid")):
        assert r.rmse == pytest.approx(reference_ape(est.poses, gt.poses, how), rel=1e-9, abs=1e-12), how
    # The rigid fit is the best rigid motion, the origin alignment one of them; no alignment sees the frames.
    assert rigid.rmse <= origin.rmse < none.rmse and none.rmse > 5.0
    np.testing.assert_allclose(origin.est_aligned[0], gt.poses[0], atol=1e-12)


def test_exact_copy_in_another_frame():
    _, gt = planted()
    T = np.array([10.0, -3.0, -1.2])
    est = Trajectory(gt.stamps, se2.compose(T, gt.poses))
    assert ate(est, gt, align=True).rmse < 1e-9 and ate(est, gt, align=False, align_origin=True).rmse < 1e-9
    assert ate(est, gt, align=False).rmse == pytest.approx(reference_ape(est.poses, gt.poses, "none"))
    with pytest.raises(ValueError, match="one alignment"):
        ate(est, gt, align=True, align_origin=True)


def test_eval_cli_options(tmp_path, capsys):
    est, gt = planted()
    write_tum(tmp_path / "est.tum", est)
    write_tum(tmp_path / "gt.tum", gt)
    est, gt = read_tum(tmp_path / "est.tum"), read_tum(tmp_path / "gt.tum")  # as written (TUM rounding)
    for flags, how in (([], "none"), (["--align-origin"], "origin"), (["--align"], "rigid")):
        assert main(["eval", str(tmp_path / "est.tum"), "--ground-truth", str(tmp_path / "gt.tum"), "--json",
                     *flags]) == 0
        r = json.loads(capsys.readouterr().out)["ate"]
        assert r["alignment"] == how
        assert r["rmse"] == pytest.approx(reference_ape(est.poses, gt.poses, how), rel=1e-9)
    with pytest.raises(SystemExit):  # one alignment at a time (argparse: exit 2)
        main(["eval", str(tmp_path / "est.tum"), "--ground-truth", str(tmp_path / "gt.tum"), "--align",
              "--align-origin"])
    capsys.readouterr()
    rel = tmp_path / "r.relations"
    rel.write_text(f"{gt.stamps[0]} {gt.stamps[5]} 0 0 0 0 0 0\n")
    assert main(["eval", str(tmp_path / "est.tum"), "--relations", str(rel), "--align"]) == 2


def test_run_report_keys_agree_with_eval(tmp_path, capsys):
    sim, out = tmp_path / "sim", tmp_path / "run"
    assert main(["sim", "office", "-o", str(sim), "--scans", "150", "--seed", "5", "--format", "carmen",
                 "--no-progress"]) == 0
    assert main(["run", str(sim / "log.clf.gz"), "-o", str(out), "--quiet", "--no-loops",
                 "--ground-truth", str(sim / "ground_truth.tum")]) == 0
    g = json.loads((out / "report.json").read_text())["ground_truth"]["ate_closed"]
    assert set(g) == {"rmse_aligned", "rmse_origin_aligned", "rmse_unaligned"}
    capsys.readouterr()
    for key, flags in (("rmse_unaligned", []), ("rmse_origin_aligned", ["--align-origin"]),
                       ("rmse_aligned", ["--align"])):
        assert main(["eval", str(out / "trajectory.tum"), "--ground-truth", str(sim / "ground_truth.tum"),
                     "--json", *flags]) == 0
        assert json.loads(capsys.readouterr().out)["ate"]["rmse"] == pytest.approx(g[key], abs=2e-6), key
    # The run starts at the origin, the simulated truth at (2.5, 1.5): only no alignment sees that.
    assert g["rmse_aligned"] <= g["rmse_origin_aligned"] < 1.0 < g["rmse_unaligned"]
