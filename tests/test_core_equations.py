"""Each equation of the Xu-Yang controller against values worked out by hand.

Equation numbers are the paper's (/work/shared/paper/xu-yang-tracking-control.txt);
"note n" refers to the corrections in ERRATA.md beside it. Hand computations
are written in the comments; the numbers were checked with a pocket calculator
(to the digits quoted) and the tolerances are set accordingly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zentrack.schemas.config import ControllerParams, RobotLimits, WheelModel
from zentrack.services.core.angles import wrap_angle
from zentrack.services.core.control import (
    ControlInputs,
    ShuntingActivities,
    angular_switching,
    control_step,
    linear_switching,
    saturate,
)
from zentrack.services.core.error_posture import (
    ErrorPosture,
    error_dynamics,
    error_posture,
    posture_from_error,
)
from zentrack.services.core.landing_curve import landing_curve
from zentrack.services.core.reference_path import (
    ReferenceArrays,
    ReferencePaths,
    advance_reference,
    posture_at,
)
from zentrack.services.core.robot_model import (
    RobotState,
    arc_step,
    robot_step,
    saturate_command,
    wheel_accelerations,
    wheel_rates,
    wheel_violations,
)
from zentrack.services.core.shunting import shunting_equilibrium, shunting_step

PI = math.pi
FAST = settings(max_examples=200, deadline=None, database=None)


def arr(*values: float) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| modulo 2π, in [0, π]."""
    d = np.mod(np.asarray(a) - np.asarray(b), 2 * PI)
    return np.minimum(d, 2 * PI - d)


finite_angle = st.floats(-PI, PI, allow_nan=False)
coordinate = st.floats(-1e3, 1e3, allow_nan=False)


# --------------------------------------------------------------------------- angles


class TestWrapAngle:
    def test_pi_stays_pi_and_minus_pi_becomes_pi(self) -> None:
        assert wrap_angle(PI) == PI
        assert wrap_angle(-PI) == PI
        # 3π and −3π are odd multiples of π: both wrap to π (to rounding of 3π).
        assert wrap_angle(3 * PI) == pytest.approx(PI, abs=1e-15)
        assert wrap_angle(-3 * PI) == pytest.approx(PI, abs=1e-15)

    def test_hand_values(self) -> None:
        # 6 − 2π = −0.28318530717958623; −6 + 2π = +0.28318530717958623;
        # 2π → 0; 7π/2 → −π/2; −7π/2 → π/2.
        got = wrap_angle(arr(6.0, -6.0, 2 * PI, 3.5 * PI, -3.5 * PI))
        want = arr(-0.28318530717958623, 0.28318530717958623, 0.0, -PI / 2, PI / 2)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)

    def test_just_above_pi_is_not_minus_pi(self) -> None:
        # Regression: np.mod(π − a, 2π) rounds up to exactly 2π for a = π + 1 ulp,
        # which used to give −π, outside (−π, π].
        a = np.nextafter(PI, 4.0)
        w = float(wrap_angle(a))
        assert -PI < w <= PI
        assert angle_diff(w, a) <= 1e-15

    @FAST
    @given(st.floats(-PI, PI, allow_nan=False).filter(lambda a: a > -PI))
    def test_in_range_values_unchanged_bit_for_bit(self, a: float) -> None:
        w = wrap_angle(a)
        assert w.tobytes() == np.float64(a).tobytes()
        assert wrap_angle(w).tobytes() == w.tobytes()

    @FAST
    @given(st.floats(-1e6, 1e6, allow_nan=False))
    def test_range_equivalence_and_idempotence(self, a: float) -> None:
        w = wrap_angle(a)
        assert -PI < w <= PI
        # w ≡ a (mod 2π), to the rounding of a.
        assert angle_diff(w, a) <= 1e-15 * max(1.0, abs(a)) * 8
        assert wrap_angle(w).tobytes() == w.tobytes()

    def test_vectorised_keeps_shape(self) -> None:
        a = np.linspace(-20, 20, 41).reshape(41)
        assert wrap_angle(a).shape == (41,)


# --------------------------------------------------------------------------- eq. 2, 3


class TestErrorPosture:
    def test_eq2_hand_values(self) -> None:
        # p_t = (1, 2, π/2), p_c = (0, 0, 0): dx = 1, dy = 2, cos θ_t = 0, sin θ_t = 1
        # e_x =  dx·0 + dy·1 = 2
        # e_y = −dx·1 + dy·0 = −1
        # e_θ = π/2 − 0 = π/2
        e = error_posture(arr(1.0), arr(2.0), arr(PI / 2), arr(0.0), arr(0.0), arr(0.0))
        np.testing.assert_allclose(e.e_x, [2.0], atol=1e-15)
        np.testing.assert_allclose(e.e_y, [-1.0], atol=1e-15)
        np.testing.assert_allclose(e.e_theta, [PI / 2], atol=1e-15)

    def test_eq2_rotated_frame(self) -> None:
        # p_t = (0, 0, π/4), p_c = (−1, 0, π/4): dx = 1, dy = 0
        # e_x = cos(π/4) = 0.70710678, e_y = −sin(π/4) = −0.70710678, e_θ = 0.
        e = error_posture(arr(0.0), arr(0.0), arr(PI / 4), arr(-1.0), arr(0.0), arr(PI / 4))
        np.testing.assert_allclose(e.e_x, [0.7071067811865476], atol=1e-15)
        np.testing.assert_allclose(e.e_y, [-0.7071067811865476], atol=1e-15)
        assert e.e_theta[0] == 0.0

    def test_eq2_heading_error_is_wrapped(self) -> None:
        # θ_t − θ_c = 3 − (−3) = 6 → 6 − 2π = −0.28318530717958623
        # θ_t − θ_c = −3 − 3 = −6 → −6 + 2π = +0.28318530717958623
        # θ_t − θ_c = π − 0 = π stays π; 0 − π = −π → π.
        z = np.zeros(4)
        e = error_posture(z, z, arr(3.0, -3.0, PI, 0.0), z, z, arr(-3.0, 3.0, 0.0, PI))
        np.testing.assert_allclose(e.e_theta, [-0.28318530717958623, 0.28318530717958623, PI, PI], atol=1e-15)
        assert e.e_theta[2] == PI and e.e_theta[3] == PI

    def test_eq3_hand_values(self) -> None:
        # e = (0.5, −0.2, 0.3), v_t = 1, ω_t = 0.1, v_c = 0.8, ω_c = 0.05
        # ė_x = 1 − 0.8 cos 0.3 + 0.1·(−0.2) = 1 − 0.76426919 − 0.02 = 0.21573081
        # ė_y = −0.1·0.5 + 0.8 sin 0.3 = −0.05 + 0.23641617 = 0.18641617
        # ė_θ = 0.1 − 0.05 = 0.05
        rates = error_dynamics(ErrorPosture(arr(0.5), arr(-0.2), arr(0.3)), arr(1.0), arr(0.1), arr(0.8), arr(0.05))
        np.testing.assert_allclose(rates.e_x, [0.21573081], atol=1e-8)
        np.testing.assert_allclose(rates.e_y, [0.18641617], atol=1e-8)
        np.testing.assert_allclose(rates.e_theta, [0.05], atol=1e-15)

    def test_eq3_is_the_time_derivative_of_eq2(self) -> None:
        # Reference on a circle (v_t = 1, ω_t = 0.3), robot on its own arc
        # (v_c = 0.7, ω_c = −0.4): central differences of eq. 2 equal eq. 3.
        paths = ReferencePaths(arr(0.3), arr(-0.2), arr(0.4), arr(1.0), arr(0.3))
        robot = ReferencePaths(arr(-1.0), arr(0.5), arr(1.1), arr(0.7), arr(-0.4))
        h = 1e-5
        for t in (0.0, 0.7, 2.5, 6.0):
            errs = []
            for s in (t - h, t, t + h):
                ref, cur = posture_at(paths, s), posture_at(robot, s)
                errs.append(error_posture(ref.x, ref.y, ref.theta, cur.x, cur.y, cur.theta))
            rates = error_dynamics(errs[1], paths.v, paths.omega, robot.v, robot.omega)
            for k in range(3):
                if k == 2:
                    fd = wrap_angle(errs[2][k] - errs[0][k]) / (2 * h)
                else:
                    fd = (errs[2][k] - errs[0][k]) / (2 * h)
                np.testing.assert_allclose(fd, rates[k], rtol=0, atol=1e-8)

    @FAST
    @given(
        x_t=coordinate,
        y_t=coordinate,
        theta_t=finite_angle,
        e_x=st.floats(-100, 100),
        e_y=st.floats(-100, 100),
        e_theta=finite_angle,
    )
    def test_posture_from_error_inverts_eq2(
        self, x_t: float, y_t: float, theta_t: float, e_x: float, e_y: float, e_theta: float
    ) -> None:
        ref = (arr(x_t), arr(y_t), arr(theta_t))
        x_c, y_c, theta_c = posture_from_error(*ref, ErrorPosture(arr(e_x), arr(e_y), arr(e_theta)))
        assert -PI < theta_c[0] <= PI
        back = error_posture(*ref, x_c, y_c, theta_c)
        np.testing.assert_allclose(back.e_x, [e_x], rtol=0, atol=1e-12)
        np.testing.assert_allclose(back.e_y, [e_y], rtol=0, atol=1e-12)
        assert angle_diff(back.e_theta, e_theta)[0] <= 1e-14
        assert -PI < back.e_theta[0] <= PI

    @FAST
    @given(
        x_t=coordinate,
        y_t=coordinate,
        theta_t=finite_angle,
        x_c=coordinate,
        y_c=coordinate,
        theta_c=finite_angle,
    )
    def test_eq2_then_inverse_returns_the_posture(
        self, x_t: float, y_t: float, theta_t: float, x_c: float, y_c: float, theta_c: float
    ) -> None:
        ref = (arr(x_t), arr(y_t), arr(theta_t))
        e = error_posture(*ref, arr(x_c), arr(y_c), arr(theta_c))
        x, y, theta = posture_from_error(*ref, e)
        np.testing.assert_allclose(x, [x_c], rtol=0, atol=1e-9)
        np.testing.assert_allclose(y, [y_c], rtol=0, atol=1e-9)
        assert angle_diff(theta, theta_c)[0] <= 1e-14


# --------------------------------------------------------------------------- eq. 14


def euler_shunting(
    zeta: np.ndarray,
    e: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    D: np.ndarray,
    dt: np.ndarray,
    n: int,
) -> np.ndarray:
    """Eq. 14 as printed, integrated by explicit Euler with n substeps."""
    s_plus, s_minus = np.maximum(e, 0.0), np.maximum(-e, 0.0)
    h = dt / n
    z = np.array(zeta, dtype=np.float64)
    for _ in range(n):
        z = z + h * (-A * z + (B - z) * s_plus - (D + z) * s_minus)
    return z


class TestShunting:
    def test_equilibrium_hand_values(self) -> None:
        # A = B = D = 1: e = 0.5 → 0.5/1.5 = 1/3; e = −2 → −2/3; e = 0 → 0.
        np.testing.assert_allclose(
            shunting_equilibrium(arr(0.5, -2.0, 0.0), A=1, B=1, D=1),
            [1 / 3, -2 / 3, 0.0],
            atol=1e-15,
        )
        # A = 2, B = 3, D = 0.5: e = 1 → 3/3 = 1; e = −1 → −0.5/3 = −1/6.
        np.testing.assert_allclose(shunting_equilibrium(arr(1.0, -1.0), A=2, B=3, D=0.5), [1.0, -1 / 6], atol=1e-15)

    def test_exact_step_hand_value(self) -> None:
        # A = B = D = 1, e = 0.8, ζ0 = −0.5, dt = 0.1:
        # rate = 1.8, ζ∞ = 0.8/1.8 = 0.44444444, exp(−0.18) = 0.83527021
        # ζ = 0.44444444 + (−0.5 − 0.44444444)·0.83527021 = −0.34442187
        z = shunting_step(arr(-0.5), arr(0.8), A=1, B=1, D=1, dt=0.1)
        np.testing.assert_allclose(z, [-0.34442187], atol=1e-8)

    def test_exact_step_matches_fine_euler_integration(self) -> None:
        # Many (A, B, D, dt, e, ζ0) at once; Euler with n and 2n substeps,
        # Richardson-extrapolated (2·E_2n − E_n) to remove the O(h) term.
        rng = np.random.default_rng(14)
        cases = [(A, B, D, dt) for A, B, D in ((1, 1, 1), (5, 1, 1), (0.3, 2, 0.7)) for dt in (0.02, 0.5)]
        m = 64
        A, B, D, dt = (np.repeat([c[i] for c in cases], m).astype(float) for i in range(4))
        e = rng.uniform(-3, 3, A.size)
        zeta = rng.uniform(-D, B)
        exact = shunting_step(zeta, e, A=A, B=B, D=D, dt=dt)  # type: ignore[arg-type]
        coarse = euler_shunting(zeta, e, A, B, D, dt, n=10_000)
        fine = euler_shunting(zeta, e, A, B, D, dt, n=20_000)
        # plain Euler is already within 1e-4; the extrapolation within 1e-8
        np.testing.assert_allclose(exact, fine, rtol=0, atol=1e-4)
        np.testing.assert_allclose(exact, 2 * fine - coarse, rtol=0, atol=1e-8)

    def test_exact_step_composes(self) -> None:
        # Two steps of dt equal one step of 2 dt for a held input (exact solution).
        z0, e = arr(0.3, -0.9, 0.0), arr(-1.5, 0.2, 4.0)
        one = shunting_step(z0, e, A=1, B=1, D=1, dt=0.4)
        two = shunting_step(shunting_step(z0, e, A=1, B=1, D=1, dt=0.2), e, A=1, B=1, D=1, dt=0.2)
        np.testing.assert_allclose(one, two, rtol=0, atol=1e-15)

    def test_dt_zero_and_large(self) -> None:
        z0, e = arr(0.3, -0.9), arr(-1.5, 0.2)
        np.testing.assert_allclose(shunting_step(z0, e, A=1, B=1, D=1, dt=0.0), z0, atol=1e-15)
        np.testing.assert_allclose(
            shunting_step(z0, e, A=1, B=1, D=1, dt=1e3),
            shunting_equilibrium(e, A=1, B=1, D=1),
            atol=1e-15,
        )

    @FAST
    @given(
        data=st.data(),
        A=st.floats(0.01, 100),
        B=st.floats(0.01, 100),
        D=st.floats(0.01, 100),
        dt=st.floats(0.0, 1e3),
    )
    def test_stays_in_bounds_for_any_input_and_dt(
        self, data: st.DataObject, A: float, B: float, D: float, dt: float
    ) -> None:
        zeta = arr(data.draw(st.floats(-D, B)))
        inputs = data.draw(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=30))
        for e in inputs:
            zeta = shunting_step(zeta, arr(e), A=A, B=B, D=D, dt=dt)
            assert -D <= zeta[0] <= B, (zeta, e)
            equilibrium = shunting_equilibrium(arr(e), A=A, B=B, D=D)
            assert -D <= equilibrium[0] <= B

    @FAST
    @given(zeta=st.floats(-1, 1), inputs=st.lists(st.floats(-1e9, 1e9), min_size=1, max_size=30))
    def test_paper_bounds_exact(self, zeta: float, inputs: list[float]) -> None:
        # B = D = 1 (the paper's values): ζ stays in [−1, 1] for the controller's dt.
        z = arr(zeta)
        for e in inputs:
            z = shunting_step(z, arr(e), A=1.0, B=1.0, D=1.0, dt=0.02)
            assert -1.0 <= z[0] <= 1.0


# --------------------------------------------------------------------------- eq. 17


class TestLandingCurve:
    def test_hand_values(self) -> None:
        # c_e = 0.5, e_y = 0.5: |e_y/c_e| = 1, tan(θ_p − θ_t) = 3·0.5·1 = 1.5
        # θ_p − θ_t = arctan 1.5 = 0.98279372
        # ω_p = ω_t + 2·1^(−1/3)·ė_y/(1 + 1.5²) = 0.1 + 2·0.2/3.25 = 0.22307692
        lc = landing_curve(arr(0.5), arr(0.2), arr(0.1), c_e=0.5, omega_p_max=1.0)
        np.testing.assert_allclose(lc.landing_angle, [0.98279372], atol=1e-8)
        np.testing.assert_allclose(lc.omega_p, [0.22307692], atol=1e-8)

    def test_hand_values_negative_side(self) -> None:
        # c_e = 0.5, e_y = −4: |e_y/c_e| = 8, 8^(2/3) = 4, tan = 3·0.5·4 = 6
        # θ_p − θ_t = sgn(−4)·arctan 6 = −1.40564765 (note 2: sign follows e_y)
        # ω_p = 0 + 2·8^(−1/3)·(−0.3)/(1 + 36) = 2·0.5·(−0.3)/37 = −0.00810811
        # (note 1: the derivative uses ė_y = −0.3, not e_y = −4)
        lc = landing_curve(arr(-4.0), arr(-0.3), arr(0.0), c_e=0.5, omega_p_max=1.0)
        np.testing.assert_allclose(lc.landing_angle, [-1.40564765], atol=1e-8)
        np.testing.assert_allclose(lc.omega_p, [-0.00810811], atol=1e-8)

    def test_odd_symmetry(self) -> None:
        e_y = np.linspace(-5, 5, 101)
        rate = np.cos(e_y)
        zero = np.zeros_like(e_y)
        pos = landing_curve(e_y, rate, zero, c_e=0.3, omega_p_max=2.0)
        neg = landing_curve(-e_y, -rate, zero, c_e=0.3, omega_p_max=2.0)
        np.testing.assert_array_equal(pos.landing_angle, -neg.landing_angle)
        np.testing.assert_array_equal(pos.omega_p, -neg.omega_p)

    @pytest.mark.parametrize("sign", [1.0, -1.0])
    def test_omega_p_is_time_derivative_of_theta_p(self, sign: float) -> None:
        # Along e_y(t) = ±(0.8 + 0.5 sin 1.3t) (never 0), ė_y(t) = ±0.65 cos 1.3t,
        # θ_p(t) − θ_t(t) from eq. 17; with ω_t = 0.07 (θ_t = 0.07 t) and a huge bound
        # (never clipped), ω_p must equal d θ_p/dt by central differences.
        c_e, omega_t, h = 0.7, 0.07, 1e-6
        t = np.linspace(0, 10, 201)

        def e_y(s: np.ndarray) -> np.ndarray:
            return sign * (0.8 + 0.5 * np.sin(1.3 * s))

        rate = sign * 0.65 * np.cos(1.3 * t)
        lc = landing_curve(e_y(t), rate, np.full_like(t, omega_t), c_e=c_e, omega_p_max=1e9)

        def theta_p(s: np.ndarray) -> np.ndarray:
            z = np.zeros_like(s)
            return omega_t * s + landing_curve(e_y(s), z, z, c_e=c_e, omega_p_max=1e9)[0]

        fd = (theta_p(t + h) - theta_p(t - h)) / (2 * h)
        np.testing.assert_allclose(lc.omega_p, fd, rtol=1e-6, atol=1e-8)

    def test_omega_p_derivative_along_a_kinematic_trajectory(self) -> None:
        # A robot on an arc (v = 1, ω = 0.15) approaching a circle reference
        # (v_t = 1, ω_t = 0.1): e_y(t) from eq. 2, ė_y(t) from eq. 3. While e_y
        # stays away from 0 and the term is not clipped, ω_p = d θ_p/dt.
        ref_path = ReferencePaths(arr(0.0), arr(0.0), arr(0.0), arr(1.0), arr(0.1))
        robot = ReferencePaths(arr(0.0), arr(-2.0), arr(0.0), arr(1.0), arr(0.15))
        c_e, h = 0.5, 1e-6

        def errors(s: float) -> ErrorPosture:
            ref, cur = posture_at(ref_path, s), posture_at(robot, s)
            return error_posture(ref.x, ref.y, ref.theta, cur.x, cur.y, cur.theta)

        def theta_p(s: float) -> np.ndarray:
            e = errors(s)
            z = np.zeros(1)
            return posture_at(ref_path, s).theta + landing_curve(e.e_y, z, z, c_e=c_e, omega_p_max=1)[0]

        checked = 0
        for s in np.linspace(0.0, 8.0, 33):
            e = errors(s)
            if abs(e.e_y[0]) < 0.05:
                continue
            rates = error_dynamics(e, ref_path.v, ref_path.omega, robot.v, robot.omega)
            lc = landing_curve(e.e_y, rates.e_y, ref_path.omega, c_e=c_e, omega_p_max=1e9)
            fd = wrap_angle(theta_p(s + h) - theta_p(s - h)) / (2 * h)
            np.testing.assert_allclose(lc.omega_p, fd, rtol=1e-6, atol=1e-8)
            checked += 1
        assert checked > 20

    def test_clipped_at_omega_p_max(self) -> None:
        # e_y = 1e-6, c_e = 0.5: 2·(2e-6)^(−1/3) ≈ 159 per unit ė_y → clipped to ±0.4.
        lc = landing_curve(arr(1e-6, 1e-6), arr(1.0, -1.0), arr(0.1, 0.1), c_e=0.5, omega_p_max=0.4)
        np.testing.assert_allclose(lc.omega_p, [0.5, -0.3], atol=1e-15)
        # The clip is on the feed-forward |ω_p − ω_t|, not on ω_p itself.
        lc = landing_curve(arr(1.0), arr(100.0), arr(-2.0), c_e=0.5, omega_p_max=0.4)
        assert lc.omega_p[0] == pytest.approx(-1.6, abs=1e-15)

    def test_defined_and_finite_at_e_y_zero(self) -> None:
        # At e_y = 0: sgn = 0, θ_p = θ_t; the −1/3 term is defined by its limit,
        # a saturated ±ω_p,max·sgn(ė_y) (note 3), and 0 when ė_y = 0.
        e_y = arr(0.0, 0.0, 0.0, -0.0)
        lc = landing_curve(e_y, arr(0.5, 0.0, -0.5, 0.5), arr(0.1, 0.1, 0.1, 0.0), c_e=0.5, omega_p_max=1.0)
        np.testing.assert_array_equal(lc.landing_angle, [0.0, 0.0, 0.0, 0.0])
        np.testing.assert_allclose(lc.omega_p, [1.1, 0.1, -0.9, 1.0], atol=1e-15)

    def test_landing_angle_continuous_at_zero(self) -> None:
        # θ_p − θ_t → 0 like |e_y|^(2/3): for e_y = 1e-300 it is ~1e-200, not a
        # finite jump. (Regression: the singular floor used to leak into θ_p.)
        lc = landing_curve(
            arr(1e-300, -5e-324, 1e-20), arr(0.0, 0.0, 0.0), arr(0.0, 0.0, 0.0), c_e=2.0, omega_p_max=1.0
        )
        assert abs(lc.landing_angle[0]) < 1e-190
        assert abs(lc.landing_angle[1]) < 1e-200
        # 3·2·(1e-20/2)^(2/3) = 6·(5e-21)^(2/3) = 6·2.924e-14 = 1.7544e-13
        assert lc.landing_angle[2] == pytest.approx(1.7544e-13, rel=1e-3)

    @FAST
    @given(
        e_y=st.floats(-1e6, 1e6),
        rate=st.floats(-1e6, 1e6),
        omega_t=st.floats(-1, 1),
        c_e=st.floats(0.01, 10),
        omega_p_max=st.floats(1e-3, 100),
    )
    def test_bounded_finite_and_signed(
        self, e_y: float, rate: float, omega_t: float, c_e: float, omega_p_max: float
    ) -> None:
        lc = landing_curve(arr(e_y), arr(rate), arr(omega_t), c_e=c_e, omega_p_max=omega_p_max)
        angle, omega_p = lc.landing_angle[0], lc.omega_p[0]
        assert math.isfinite(angle) and math.isfinite(omega_p)
        assert abs(angle) <= PI / 2
        assert abs(omega_p - omega_t) <= omega_p_max * (1 + 1e-15) + 1e-15
        assert np.sign(angle) == np.sign(e_y) or angle == 0.0
        expected = np.sign(e_y) * math.atan(3 * c_e * (abs(e_y) / c_e) ** (2 / 3))
        assert angle == pytest.approx(expected, rel=1e-12, abs=1e-300)


# --------------------------------------------------------------------------- eqs. 15-16, 18-19


class TestSwitchingAndSaturation:
    def test_eq15_hand_value(self) -> None:
        # e_x = 0.6, ė_x = −0.1, v_s1 = 0.5, a_max = 0.3:
        # v_s = −0.1 + sqrt(2·0.3·0.6)·0.5 = −0.1 + 0.6·0.5 = 0.2
        v_s = linear_switching(arr(0.6), arr(-0.1), arr(0.5), a_max=0.3)
        np.testing.assert_allclose(v_s, [0.2], atol=1e-15)
        # |e_x| is used under the root: e_x = −0.6, v_s1 = −0.5 → −0.1 − 0.3 = −0.4
        v_s = linear_switching(arr(-0.6), arr(-0.1), arr(-0.5), a_max=0.3)
        np.testing.assert_allclose(v_s, [-0.4], atol=1e-15)

    def test_eq16_saturation(self) -> None:
        # v_s/dt with dt = 0.02: 0.2/0.02 = 10 → a_max = 0.3; −10 → −0.3;
        # 0.002/0.02 = 0.1 → 0.1 (linear zone).
        np.testing.assert_array_equal(saturate(arr(0.2, -0.2, 0.002) / 0.02, 0.3), arr(0.3, -0.3, 0.002 / 0.02))
        assert saturate(arr(0.3), 0.3)[0] == 0.3

    def test_eq18_hand_value_with_beta_max(self) -> None:
        # θ_p − θ_c = −0.15, ω_p = 0.2, ω_c = 0.05, ω_s1 = −0.4, β_max = 1.2:
        # ω_s = (0.2 − 0.05) + sqrt(2·1.2·0.15)·(−0.4) = 0.15 + 0.6·(−0.4) = −0.09
        w_s = angular_switching(arr(-0.15), arr(0.2), arr(0.05), arr(-0.4), beta_max=1.2)
        np.testing.assert_allclose(w_s, [-0.09], atol=1e-15)
        # Note 4: the root uses β_max. With β_max = 0.3: sqrt(0.09) = 0.3,
        # ω_s = 0.15 − 0.12 = 0.03.
        w_s = angular_switching(arr(-0.15), arr(0.2), arr(0.05), arr(-0.4), beta_max=0.3)
        np.testing.assert_allclose(w_s, [0.03], atol=1e-15)

    def test_eq19_saturation(self) -> None:
        # ω_s/dt = −0.09/0.02 = −4.5 → −β_max = −1.2; 0.01/0.02 = 0.5 → 0.5.
        np.testing.assert_allclose(saturate(arr(-0.09, 0.01) / 0.02, 1.2), [-1.2, 0.5], atol=1e-15)

    def test_control_step_hand_value(self) -> None:
        # Reference at the origin heading 0, v_t = 1, ω_t = 0; robot at (−0.5, −1),
        # heading 0, v_c = 1.1, ω_c = 0. dt = 1, A = B = D = 1, c_e = 0.5.
        # eq. 2: e = (0.5, 1, 0); eq. 3: ė_x = 1 − 1.1 = −0.1, ė_y = 0.
        # Linear: v_s1 = (0.5/1.5)(1 − e^(−1.5)) = 0.25895661
        #   v_s = −0.1 + sqrt(2·0.3·0.5)·0.25895661 = −0.1 + 0.54772256·0.25895661 = 0.04183638
        #   a = v_s/dt = 0.04183638 (inside the box).
        # Steering: tan(θ_p − θ_t) = 3·0.5·2^(2/3) = 2.38110158, θ_p − θ_t = 1.17319071,
        #   ω_p = 0 (ė_y = 0), θ_p − θ_c = 1.17319071,
        #   ω_s1 = (1.17319071/2.17319071)(1 − e^(−2.17319071)) = 0.47840500
        #   ω_s = 0 + sqrt(2·1.2·1.17319071)·0.47840500 = 1.67799216·0.478405 = 0.80275985
        #   β = 0.80275985 (inside the box).
        params = ControllerParams(dt=1.0)
        one, zero = arr(1.0), arr(0.0)
        inputs = ControlInputs(zero, zero, zero, one, zero, arr(-0.5), arr(-1.0), zero, arr(1.1), zero)
        activities, out = control_step(ShuntingActivities.zeros(1), inputs, params)
        np.testing.assert_allclose(activities.v_s1, [0.25895661], atol=1e-8)
        np.testing.assert_allclose(activities.omega_s1, [0.47840500], atol=1e-8)
        np.testing.assert_allclose(out.linear_accel, [0.04183638], atol=1e-8)
        np.testing.assert_allclose(out.angular_accel, [0.80275985], atol=1e-8)
        np.testing.assert_allclose(out.landing_heading_error, [1.17319071], atol=1e-8)
        np.testing.assert_allclose(out.omega_p, [0.0], atol=1e-15)
        np.testing.assert_allclose(out.errors.e_x, [0.5], atol=1e-15)
        np.testing.assert_allclose(out.errors.e_y, [1.0], atol=1e-15)

    def test_control_step_saturates_to_the_box(self) -> None:
        # Same robot with dt = 0.02: v_s/dt and ω_s/dt are large → a, β at the bounds.
        # ω_s1 = 0.53984710·(1 − e^(−0.04346381)) = 0.02296121,
        # ω_s/dt = 1.67799216·0.02296121/0.02 = 1.9264 > 1.2 → β = 1.2.
        params = ControllerParams()
        one, zero = arr(1.0), arr(0.0)
        inputs = ControlInputs(zero, zero, zero, one, zero, arr(-0.5), arr(-1.0), zero, arr(1.1), zero)
        _, out = control_step(ShuntingActivities.zeros(1), inputs, params)
        assert out.angular_accel[0] == 1.2
        assert abs(out.linear_accel[0]) <= 0.3


# --------------------------------------------------------------------------- eqs. 9-11, 5-6


def state(x: float, y: float, theta: float, v: float, omega: float) -> RobotState:
    return RobotState(arr(x), arr(y), arr(theta), arr(v), arr(omega))


BIG = RobotLimits(a_max=1e9, beta_max=1e9)


class TestRobotModel:
    def test_eq9_velocity_update(self) -> None:
        # v = 1 + 0.2·0.1 = 1.02, ω = 0 + (−0.5)·0.1 = −0.05
        s = robot_step(state(0, 0, 0, 1.0, 0.0), arr(0.2), arr(-0.5), BIG, 0.1)
        np.testing.assert_allclose(s.v, [1.02], atol=1e-15)
        np.testing.assert_allclose(s.omega, [-0.05], atol=1e-15)

    def test_acceleration_box_enforced(self) -> None:
        limits = RobotLimits(a_max=0.3, beta_max=1.2)
        a, beta = saturate_command(arr(5.0, -5.0, 0.1), arr(-9.0, 9.0, 0.5), limits)
        np.testing.assert_array_equal(a, [0.3, -0.3, 0.1])
        np.testing.assert_array_equal(beta, [-1.2, 1.2, 0.5])
        # robot_step executes the saturated command: v = 1 + 0.3·0.1, ω = −1.2·0.1
        s = robot_step(state(0, 0, 0, 1.0, 0.0), arr(5.0), arr(-9.0), limits, 0.1)
        np.testing.assert_allclose(s.v, [1.03], atol=1e-15)
        np.testing.assert_allclose(s.omega, [-0.12], atol=1e-15)

    def test_eq10_quarter_circle_hand_value(self) -> None:
        # v = 1, ω = π/2, dt = 1 from (0, 0, 0): radius v/ω = 2/π = 0.63661977
        # x = 0 + (2/π)(sin(π/2) − sin 0) = 0.63661977
        # y = 0 − (2/π)(cos(π/2) − cos 0) = 0.63661977, θ = π/2
        x, y, theta = arc_step(arr(0.0), arr(0.0), arr(0.0), arr(1.0), arr(PI / 2), 1.0)
        np.testing.assert_allclose([x[0], y[0], theta[0]], [0.63661977, 0.63661977, PI / 2], atol=1e-8)

    @FAST
    @given(
        x=coordinate,
        y=coordinate,
        theta=finite_angle,
        v=st.floats(-5, 5),
        omega=st.floats(-3, 3).filter(lambda w: abs(w) >= 1e-2),
        dt=st.floats(0.01, 1.0),
    )
    def test_arc_step_equals_printed_eq10(
        self, x: float, y: float, theta: float, v: float, omega: float, dt: float
    ) -> None:
        xn, yn, thetan = arc_step(arr(x), arr(y), arr(theta), arr(v), arr(omega), dt)
        theta1 = theta + omega * dt
        x10 = x + v / omega * (math.sin(theta1) - math.sin(theta))
        y10 = y - v / omega * (math.cos(theta1) - math.cos(theta))
        # eq. 10 itself loses ~eps·|v/ω| to cancellation; 1e-9 is far above that.
        assert xn[0] == pytest.approx(x10, abs=1e-9)
        assert yn[0] == pytest.approx(y10, abs=1e-9)
        assert -PI < thetan[0] <= PI
        assert angle_diff(thetan, theta1)[0] <= 1e-15

    @FAST
    @given(x=coordinate, y=coordinate, theta=finite_angle, v=st.floats(-5, 5), dt=st.floats(0.001, 1.0))
    def test_arc_step_equals_printed_eq11_at_zero_rate(
        self, x: float, y: float, theta: float, v: float, dt: float
    ) -> None:
        xn, yn, thetan = arc_step(arr(x), arr(y), arr(theta), arr(v), arr(0.0), dt)
        # eq. 11: x + v dt cos θ, y + v dt sin θ, θ unchanged — exactly.
        assert xn[0] == x + v * dt * math.cos(theta)
        assert yn[0] == y + v * dt * math.sin(theta)
        assert thetan[0] == wrap_angle(theta)

    def test_arc_step_continuous_as_rate_vanishes(self) -> None:
        # |Δ| between ω and ω = 0 is ≤ v dt² |ω|/2 (first order in ω): no blow-up
        # from the v/ω of eq. 10 as ω → 1e-12.
        x0, y0, th0, v, dt = arr(0.4), arr(-1.0), arr(0.9), arr(1.3), 0.05
        x_ref, y_ref, _ = arc_step(x0, y0, th0, v, arr(0.0), dt)
        for w in (1e-12, -1e-12, 1e-9, 1e-6, 1e-3):
            x, y, th = arc_step(x0, y0, th0, v, arr(w), dt)
            bound = 1.3 * dt * dt * abs(w) / 2 * (1 + 1e-6) + 1e-16
            assert abs(x[0] - x_ref[0]) <= bound
            assert abs(y[0] - y_ref[0]) <= bound
            assert th[0] == pytest.approx(0.9 + w * dt, abs=1e-16)

    def test_wheel_rates_hand_value(self) -> None:
        # r = 0.1, wheel base 0.5, v = 1, ω = 0.4:
        # ω_r = (1 + 0.4·0.25)/0.1 = 11, ω_l = (1 − 0.1)/0.1 = 9
        # eq. 5 back: v = 0.05·(11 + 9) = 1, ω = (0.1/0.5)(11 − 9) = 0.4
        right, left = wheel_rates(arr(1.0), arr(0.4), WheelModel(radius=0.1, wheel_base=0.5))
        np.testing.assert_allclose([right[0], left[0]], [11.0, 9.0], atol=1e-12)

    @FAST
    @given(
        v=st.floats(-10, 10),
        omega=st.floats(-10, 10),
        r=st.floats(0.01, 1),
        base=st.floats(0.05, 2),
    )
    def test_wheel_rates_invert_eq5(self, v: float, omega: float, r: float, base: float) -> None:
        right, left = wheel_rates(arr(v), arr(omega), WheelModel(radius=r, wheel_base=base))
        assert r / 2 * (right[0] + left[0]) == pytest.approx(v, abs=1e-12)
        assert r / base * (right[0] - left[0]) == pytest.approx(omega, abs=1e-11)

    def test_wheel_accelerations_note7(self) -> None:
        # ω̇_r = (a + β D/2)/r = (0.3 + 1.2·0.25)/0.1 = 6, ω̇_l = (0.3 − 0.3)/0.1 = 0
        wheels = WheelModel(radius=0.1, wheel_base=0.5, wheel_accel_max=6.0)
        right, left = wheel_accelerations(arr(0.3), arr(1.2), wheels)
        np.testing.assert_allclose([right[0], left[0]], [6.0, 0.0], atol=1e-14)
        # exactly at the bound is not a violation; above it is.
        assert not wheel_violations(arr(0.3), arr(1.2), wheels)[0]
        tight = WheelModel(radius=0.1, wheel_base=0.5, wheel_accel_max=5.0)
        np.testing.assert_array_equal(
            wheel_violations(arr(0.3, 0.3, 0.0), arr(1.2, -1.2, 0.1), tight), [True, True, False]
        )

    def test_wheel_scaling_hand_value(self) -> None:
        # Box first (a = 0.3, β = 1.2), then peak wheel 6 > 2 → scale 1/3:
        # a = 0.1, β = 0.4, β/a = 4 kept.
        limits = RobotLimits(
            a_max=0.3, beta_max=1.2, wheels=WheelModel(radius=0.1, wheel_base=0.5, wheel_accel_max=2.0)
        )
        a, beta = saturate_command(arr(1.0), arr(5.0), limits)
        np.testing.assert_allclose([a[0], beta[0]], [0.1, 0.4], atol=1e-15)

    @FAST
    @given(
        a=st.floats(-5, 5),
        beta=st.floats(-5, 5),
        a_max=st.floats(0.01, 3),
        beta_max=st.floats(0.01, 3),
        r=st.floats(0.02, 0.5),
        base=st.floats(0.1, 1.0),
        wheel_max=st.floats(0.1, 50),
    )
    def test_wheel_scaling_keeps_ratio_and_bound(
        self,
        a: float,
        beta: float,
        a_max: float,
        beta_max: float,
        r: float,
        base: float,
        wheel_max: float,
    ) -> None:
        wheels = WheelModel(radius=r, wheel_base=base, wheel_accel_max=wheel_max)
        limits = RobotLimits(a_max=a_max, beta_max=beta_max, wheels=wheels)
        a_box = float(np.clip(a, -a_max, a_max))
        b_box = float(np.clip(beta, -beta_max, beta_max))
        a_out, b_out = saturate_command(arr(a), arr(beta), limits)
        assert abs(a_out[0]) <= a_max and abs(b_out[0]) <= beta_max
        assert not wheel_violations(a_out, b_out, wheels)[0]
        # one common factor s ∈ [0, 1] for both: a_out = s a_box, β_out = s β_box
        # (so the ratio β/a, the curvature of the manoeuvre, is kept)
        assert a_out[0] * b_box == pytest.approx(b_out[0] * a_box, abs=1e-12)
        assert abs(a_out[0]) <= abs(a_box) and abs(b_out[0]) <= abs(b_box)
        assert np.sign(a_out[0]) in (np.sign(a_box), 0.0)
        if not wheel_violations(arr(a_box), arr(b_box), wheels)[0]:
            assert (a_out[0], b_out[0]) == (a_box, b_box)


# --------------------------------------------------------------------------- reference paths


class TestReferencePaths:
    def test_line_hand_value(self) -> None:
        # x0 = 1, y0 = 2, θ0 = π/6, v = 2, t = 3: 6 m along the heading
        # x = 1 + 6 cos(π/6) = 6.19615242, y = 2 + 6 sin(π/6) = 5, θ = π/6
        p = posture_at(ReferencePaths(arr(1.0), arr(2.0), arr(PI / 6), arr(2.0), arr(0.0)), 3.0)
        np.testing.assert_allclose([p.x[0], p.y[0], p.theta[0]], [6.19615242, 5.0, PI / 6], atol=1e-8)
        assert p.v[0] == 2.0 and p.omega[0] == 0.0

    def test_circle_quarter_turn_hand_value(self) -> None:
        # v = 1, ω = 0.1 (radius 10, centre (0, 10)), t = 5π: a quarter turn
        # → (10, 10), heading π/2.
        p = posture_at(ReferencePaths(arr(0.0), arr(0.0), arr(0.0), arr(1.0), arr(0.1)), 5 * PI)
        np.testing.assert_allclose([p.x[0], p.y[0], p.theta[0]], [10.0, 10.0, PI / 2], atol=1e-12)

    @FAST
    @given(
        x0=st.floats(-100, 100),
        y0=st.floats(-100, 100),
        theta0=finite_angle,
        v=st.floats(0.1, 5),
        omega=st.floats(-1, 1).filter(lambda w: abs(w) >= 1e-3),
        t=st.floats(0, 200),
    )
    def test_circle_constant_distance_and_heading(
        self, x0: float, y0: float, theta0: float, v: float, omega: float, t: float
    ) -> None:
        paths = ReferencePaths(arr(x0), arr(y0), arr(theta0), arr(v), arr(omega))
        radius = paths.radius()[0]
        assert radius == pytest.approx(v / omega, rel=1e-15)
        # The centre is to the left of the start heading for ω > 0, right for ω < 0.
        cx, cy = x0 - radius * math.sin(theta0), y0 + radius * math.cos(theta0)
        p = posture_at(paths, t)
        assert math.hypot(p.x[0] - cx, p.y[0] - cy) == pytest.approx(abs(radius), abs=1e-9 * (1 + abs(radius)))
        assert angle_diff(p.theta, theta0 + omega * t)[0] <= 1e-12
        assert -PI < p.theta[0] <= PI

    def test_radius(self) -> None:
        # v_t/ω_t: 1/0.1 = 10 m (note 6, the paper's circle), 1/(−0.2) = −5 m, line → inf
        paths = ReferencePaths(np.zeros(3), np.zeros(3), np.zeros(3), arr(1.0, 1.0, 1.0), arr(0.1, -0.2, 0.0))
        np.testing.assert_allclose(paths.radius()[:2], [10.0, -5.0], rtol=1e-15)
        assert paths.radius()[2] == math.inf

    @FAST
    @given(
        x=st.floats(-1e4, 1e4),
        y=st.floats(-1e4, 1e4),
        theta=finite_angle.filter(lambda a: a > -PI),
        v=st.floats(-5, 5),
        omega=st.floats(-2, 2),
    )
    def test_advance_by_zero_is_identity(self, x: float, y: float, theta: float, v: float, omega: float) -> None:
        ref = ReferenceArrays(arr(x), arr(y), arr(theta), arr(v), arr(omega))
        out = advance_reference(ref, 0.0)
        for got, want in zip(out, ref, strict=True):
            np.testing.assert_array_equal(got, want)

    @FAST
    @given(
        theta0=finite_angle,
        omega=st.floats(-1, 1),
        t1=st.floats(0, 50),
        t2=st.floats(0, 50),
    )
    def test_advance_composes_with_posture_at(self, theta0: float, omega: float, t1: float, t2: float) -> None:
        paths = ReferencePaths(arr(1.0), arr(-2.0), arr(theta0), arr(1.5), arr(omega))
        later = advance_reference(posture_at(paths, t1), t2)
        direct = posture_at(paths, t1 + t2)
        np.testing.assert_allclose(later.x, direct.x, atol=1e-9)
        np.testing.assert_allclose(later.y, direct.y, atol=1e-9)
        assert angle_diff(later.theta, direct.theta)[0] <= 1e-12
