"""Sensor offsets eliminated by variable projection (identification/fit/offsets.py).

The projection must reproduce the joint least-squares fit of (u, offsets): the same
offsets, and the marginal covariance of u equal to the block of the joint inverse."""

import numpy as np

from identification.fit.offsets import OffsetBlock, offset_blocks, offset_estimates, project


def _problem(seed=0):
    rng = np.random.default_rng(seed)
    n1, n2, p = 40, 25, 3
    J = rng.normal(size=(n1 + n2, p))
    r = rng.normal(size=n1 + n2)
    blocks = (OffsetBlock(0, "p_bar", slice(0, n1)), OffsetBlock(1, "p_bar", slice(n1, n1 + n2)))
    A = np.zeros((n1 + n2, 2))
    A[:n1, 0] = 1.0
    A[n1:, 1] = 1.0
    return r, J, blocks, A


def test_offset_blocks_pick_the_named_channels():
    blocks = [(0, "y_mm", slice(0, 3)), (0, "p_bar", slice(3, 6)), (1, "p_bar", slice(6, 9))]
    got = offset_blocks(blocks, ["p_bar"])
    assert [(b.experiment, b.channel, b.rows) for b in got] == [(0, "p_bar", slice(3, 6)), (1, "p_bar", slice(6, 9))]


def test_projection_equals_joint_fit_with_offset_columns():
    r, J, blocks, A = _problem()
    sigma = 0.05  # offset coordinates in channel units: r(u, c) = r + c / sigma
    J_joint = np.hstack([J, A / sigma])
    # Gauss-Newton step of the joint problem vs. of the projected one.
    step_joint = -np.linalg.lstsq(J_joint, r, rcond=None)[0]
    rp, Jp = project(r, J, blocks)
    step_proj = -np.linalg.lstsq(Jp, rp, rcond=None)[0]
    np.testing.assert_allclose(step_proj, step_joint[:3], rtol=1e-10, atol=1e-12)
    # Marginal covariance of u: the Schur complement (exact algebra, round-off only).
    cov_joint = np.linalg.inv(J_joint.T @ J_joint)
    np.testing.assert_allclose(np.linalg.inv(Jp.T @ Jp), cov_joint[:3, :3], rtol=1e-9)
    # The offsets after the step and their standard errors (linear model: exact).
    u_step = step_proj
    r_at = r + J @ u_step
    est = offset_estimates(r_at, J, blocks, lambda c: sigma, cov_joint[:3, :3])
    c_joint = step_joint[3:]
    for (value, se), c, k in zip(est, c_joint, range(2)):
        np.testing.assert_allclose(value, c, rtol=1e-9)
        np.testing.assert_allclose(se, np.sqrt(cov_joint[3 + k, 3 + k]), rtol=1e-9)


def test_weighted_projection_equals_weighted_joint_fit():
    r, J, blocks, A = _problem(1)
    w = np.random.default_rng(2).uniform(0.05, 1.0, size=r.size)
    sw = np.sqrt(w)
    J_joint = np.hstack([J, A]) * sw[:, None]
    step_joint = -np.linalg.lstsq(J_joint, r * sw, rcond=None)[0]
    rp, Jp = project(r, J, blocks, w)
    step_proj = -np.linalg.lstsq(Jp * sw[:, None], rp * sw, rcond=None)[0]
    np.testing.assert_allclose(step_proj, step_joint[:3], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.linalg.inv((Jp * sw[:, None]).T @ (Jp * sw[:, None])),
                               np.linalg.inv(J_joint.T @ J_joint)[:3, :3], rtol=1e-8)


def test_projection_leaves_other_rows_alone():
    r, J, blocks, _ = _problem()
    rp, Jp = project(r, J, blocks[:1])
    np.testing.assert_array_equal(rp[40:], r[40:])
    np.testing.assert_array_equal(Jp[40:], J[40:])
    assert abs(np.mean(rp[:40])) < 1e-14
