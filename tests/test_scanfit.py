"""``hslam.eval.scanfit``: the truth explains a simulated log's scans better than a drifted path does."""

from __future__ import annotations

import numpy as np
import pytest

from hslam import se2
from hslam.cli import main
from hslam.config import Config
from hslam.eval.scanfit import scan_fit
from hslam.io import open_log
from hslam.io.trajectory import read_tum
from hslam.preprocess import scan_points


@pytest.fixture(scope="module")
def office(tmp_path_factory):
    d = tmp_path_factory.mktemp("scanfit")
    assert main(["sim", "office", "-o", str(d), "--seed", "1", "--scans", "900", "--format", "carmen",
                 "--no-progress"]) == 0
    cfg = Config()
    scans = list(open_log(d / "log.clf.gz", cfg.reader).scans())
    gt = read_tum(d / "ground_truth.tum")
    truth = {round(float(t), 6): p for t, p in zip(gt.stamps, gt.poses)}
    return [scan_points(s, cfg.preprocess).hits for s in scans], np.array([truth[round(s.stamp, 6)] for s in scans])


def test_the_truth_fits_its_scans_best(office):
    hits, truth = office
    rng = np.random.default_rng(0)
    steps = np.array([se2.between(truth[k - 1], truth[k]) for k in range(1, len(truth))])
    # a path with a heading random walk of 0.3 deg a step (local drift, each step still close)
    drifted = [truth[0]]
    for st in steps:
        drifted.append(se2.compose(drifted[-1], st + [0.0, 0.0, np.radians(0.3) * rng.standard_normal()]))
    # the truth with every pose jittered by 3 cm (locally worse, no drift)
    jitter = truth + np.c_[rng.normal(0.0, 0.03, (len(truth), 2)), np.zeros(len(truth))]
    fit_truth, fit_drift, fit_jitter = scan_fit(hits, [truth, np.array(drifted), jitter])
    print(fit_truth, fit_drift, fit_jitter)
    assert fit_truth.revisit_scans > 100  # the office route comes back
    assert fit_truth.neighbours > fit_jitter.neighbours + 0.02  # measured 0.963 against 0.929
    assert fit_truth.revisits > fit_drift.revisits + 0.1  # measured 0.914 against 0.034
    assert fit_truth.revisits > fit_jitter.revisits


def test_trajectories_of_other_lengths_are_refused(office):
    hits, truth = office
    with pytest.raises(ValueError, match="scans but trajectories"):
        scan_fit(hits, [truth[:-1]])


def test_a_true_relation_explains_its_two_scans_and_a_wrong_one_does_not(office):
    """``pair_fits`` (tools/relations_fit.py): scans 10 apart overlaid by their true relative pose share most
    returns; a relation 0.3 m or 5 deg off shares far fewer; a scan without returns scores nan."""
    from hslam.eval.scanfit import pair_fits
    hits, truth = office
    ks = np.arange(0, len(truth) - 10, 37)
    true = np.array([se2.between(truth[k], truth[k + 10]) for k in ks])
    cands = np.stack([true, se2.compose(true, [0.3, 0.0, 0.0]), se2.compose(true, [0.0, 0.0, np.radians(5)])], axis=1)
    F = pair_fits([hits[k] for k in ks], [hits[k + 10] for k in ks], cands, tol=0.1)
    assert F.shape == (len(ks), 3) and np.median(F[:, 0]) > 0.7
    assert (F[:, 0] > F[:, 1]).mean() > 0.9 and (F[:, 0] > F[:, 2]).mean() > 0.9
    assert np.median(F[:, 0]) > np.median(F[:, 1]) + 0.1 and np.median(F[:, 0]) > np.median(F[:, 2]) + 0.2  # 0.79, 0.61, 0.42
    empty = pair_fits([np.zeros((0, 2))], [hits[0]], true[:1])
    assert empty.shape == (1, 1) and np.isnan(empty[0, 0])
