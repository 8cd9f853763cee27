import jax
import jax.numpy as jnp
import numpy as np

from fmomr_jax.model.dynamics import inertia_matrix, inertia_pattern, resolve_uncertainty, wheel_acceleration
from fmomr_jax.model.kinematics import body_to_world, forward_jacobian, inverse_jacobian, world_to_body, wrap_angle
from fmomr_jax.model.plant import rk4

R, LX, LY, MASS, IZ, IW = 0.05, 0.16, 0.12, 5.5, 6.921, 6.921


def test_forward_is_left_inverse_of_inverse_kinematics():
    J, Jf = inverse_jacobian(R, LX, LY), forward_jacobian(R, LX, LY)
    np.testing.assert_allclose(Jf @ J, np.eye(3), atol=1e-14)
    # and it is the Moore-Penrose pseudo-inverse (J has full column rank)
    np.testing.assert_allclose(Jf, np.linalg.pinv(np.asarray(J)), atol=1e-12)


def test_pure_motions_drive_the_expected_wheels():
    J = np.asarray(inverse_jacobian(R, LX, LY))
    np.testing.assert_allclose(J @ [1, 0, 0], np.full(4, 1 / R))  # forward: all wheels alike
    np.testing.assert_allclose(J @ [0, 1, 0], np.array([-1, 1, -1, 1]) / R)  # strafe: diagonals
    L = LX + LY
    np.testing.assert_allclose(J @ [0, 0, 1], np.array([-L, L, L, -L]) / R)  # spin: sides opposite


def test_inertia_symmetric_positive_definite_with_the_paper_pattern():
    M = np.asarray(inertia_matrix(R, LX, LY, MASS, IZ, IW))
    np.testing.assert_allclose(M, M.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    np.testing.assert_allclose(M, np.asarray(inertia_pattern(R, LX, LY, MASS, IZ, IW)), rtol=1e-13)
    # distinct parameters so the pattern is not satisfied by accident
    M2 = np.asarray(inertia_matrix(0.07, 0.2, 0.1, 3.0, 2.0, 0.5))
    np.testing.assert_allclose(M2, np.asarray(inertia_pattern(0.07, 0.2, 0.1, 3.0, 2.0, 0.5)), rtol=1e-13)


def test_inertia_equals_the_energy_form():
    """1/2 w^T M w = 1/2 I_w |w|^2 + 1/2 (m v_x^2 + m v_y^2 + I_z w_z^2) with v = Jf w."""
    M = np.asarray(inertia_matrix(R, LX, LY, MASS, IZ, IW))
    Jf = np.asarray(forward_jacobian(R, LX, LY))
    rng = np.random.default_rng(0)
    for w in rng.normal(size=(10, 4)) * 30:
        v = Jf @ w
        energy = 0.5 * IW * w @ w + 0.5 * (MASS * v[0] ** 2 + MASS * v[1] ** 2 + IZ * v[2] ** 2)
        np.testing.assert_allclose(0.5 * w @ M @ w, energy, rtol=1e-13)


def test_frame_rotations_are_inverse_and_wrap():
    th = 0.7
    v = jnp.array([0.3, -1.2, 0.5])
    world = body_to_world(th, v)
    np.testing.assert_allclose(world_to_body(th, world[:2]), v[:2], atol=1e-15)
    np.testing.assert_allclose(wrap_angle(jnp.array([3 * np.pi, -3 * np.pi + 0.1])), [np.pi, -np.pi + 0.1], atol=1e-12)


def test_rk4_is_fourth_order_on_the_plant():
    """Halving the step divides the error by about 2^4 = 16 (integrator order)."""
    M = inertia_matrix(R, LX, LY, MASS, IZ, IW)
    Minv, Jf = jnp.linalg.inv(M), forward_jacobian(R, LX, LY)
    F = resolve_uncertainty("paper")
    tau = jnp.array([300.0, -200.0, 150.0, 250.0])

    @jax.jit  # one dispatch per stage: the integrator below runs op by op
    def f(y, t):
        pose, w = y
        return body_to_world(pose[2], Jf @ w), wheel_acceleration(w, tau, t, Minv, jnp.ones(4), F)

    y0 = (jnp.array([0.0, 0.0, 0.3]), jnp.array([3.0, -2.0, 1.0, 4.0]))
    h = 0.2
    exact = rk4(f, y0, 0.0, h, 512)
    errors = []
    for n in (8, 16, 32):
        y = rk4(f, y0, 0.0, h, n)
        errors.append(float(jnp.max(jnp.abs(jnp.concatenate([y[0] - exact[0], y[1] - exact[1]])))))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 12) and np.all(ratios < 20), (errors, ratios)
