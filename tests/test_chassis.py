"""Chassis: parameters and checks, normal loads (static, transfer, roll-axis vs eq. A4, wheel lift), kinematics,
force rotation, yaw moment signs, aero drag."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.components import chassis as ch
from hydrojax.params import param_rows

G = 9.80665


@pytest.fixture(scope="module")
def p():
    return ch.resolve(ch.ChassisParams())


@pytest.fixture(scope="module")
def d(p):
    return ch.prepare(p)


def test_defaults_derived_izz_and_param_table(p):
    q = ch.ChassisParams()
    assert q.izz is None and q.mass == 3629.0 and q.weight_front == 0.55 and q.wheelbase == 3.67
    l_f, l_r = 3.67 * 0.45, 3.67 * 0.55
    assert p.izz == pytest.approx(0.88 * 3629.0 * l_f * l_r) and 10600.0 < p.izz < 10700.0     # SPEC §6: ~10,650
    assert ch.resolve(q.replace(izz=9000.0)).izz == 9000.0                                    # set: kept
    rows = {r["path"]: r for r in param_rows(q)}
    assert rows["izz"]["derived_from"] and rows["roll_stiffness"]["unit"] == "N m/rad"
    assert all(r["min"] < r["max"] for r in rows.values())


def test_check_roll_stiffness_rule(p):
    assert ch.check(p) == []
    # K_phi > m g (h_cg - h_ra): h_ra = 0.1 + 0.4*0.45 = 0.28 m, limit 3629*9.81*0.47 = 16.7 kN m/rad
    msgs = ch.check(p.replace(roll_stiffness=15.0e3))
    assert len(msgs) == 1 and "roll_stiffness" in msgs[0] and "h_ra" in msgs[0]
    assert ch.check(p.replace(roll_stiffness=17.0e3)) == []
    assert any("weight_front" in m for m in ch.check(p.replace(weight_front=1.2)))
    assert any("load_transfer" in m for m in ch.check(p.replace(load_transfer="bogus")))
    # an invalid design still evaluates finitely (the roll denominator is guarded)
    dd = ch.prepare(p.replace(roll_stiffness=10.0e3))
    assert np.all(np.isfinite(np.asarray(ch.normal_loads(dd, 1.0, 3.0))))


def test_static_and_longitudinal_loads(p, d):
    fz = np.asarray(ch.normal_loads(d, 0.0, 0.0))
    m = p.mass
    np.testing.assert_allclose(fz.sum(), m * G, rtol=1e-14)
    np.testing.assert_allclose(fz[:2].sum() / (m * G), 0.55, rtol=1e-14)
    assert fz[0] == fz[1] and fz[2] == fz[3]
    # longitudinal transfer m a_x h_cg / L off the front axle; the pitch moment balances
    ax = -7.0
    fz2 = np.asarray(ch.normal_loads(d, ax, 0.0))
    np.testing.assert_allclose(fz2[:2].sum() - fz[:2].sum(), -m * ax * p.h_cg / p.wheelbase, rtol=1e-13)
    np.testing.assert_allclose(np.sum(fz2 * np.asarray(d.x)), -m * ax * p.h_cg, rtol=1e-12)
    np.testing.assert_allclose(fz2.sum(), m * G, rtol=1e-14)
    # grade: normal loads sum to m g cos(theta), the weight component transfers like an inertial force
    th = 0.1
    dg = ch.prepare(p.replace(grade=th))
    fzg = np.asarray(ch.normal_loads(dg, 0.0, 0.0))
    np.testing.assert_allclose(fzg.sum(), m * G * np.cos(th), rtol=1e-13)
    np.testing.assert_allclose(float(ch.grade_force(dg)), m * G * np.sin(th), rtol=1e-14)
    np.testing.assert_allclose(np.sum(fzg * np.asarray(d.x)), -m * G * np.sin(th) * p.h_cg, rtol=1e-12)


def test_lateral_transfer_roll_axis_form(p, d):
    """SPEC §3.7: phi = m a_y (h_cg - h_ra)/(K_phi - m g (h_cg - h_ra)),
    dFz_axle = (m_axle a_y h_rc + K_phi,axle phi)/T."""
    m, ay = p.mass, 3.0
    l_f = p.wheelbase * 0.45
    h_ra = p.h_rc_front + (p.h_rc_rear - p.h_rc_front) * l_f / p.wheelbase
    arm = p.h_cg - h_ra
    phi = m * ay * arm / (p.roll_stiffness - m * G * arm)
    m_f, m_r = m * 0.55, m * 0.45
    dfz_f = (m_f * ay * p.h_rc_front + 0.3 * p.roll_stiffness * phi) / p.track_front
    dfz_r = (m_r * ay * p.h_rc_rear + 0.7 * p.roll_stiffness * phi) / p.track_rear
    fz0 = np.asarray(ch.normal_loads(d, 0.0, 0.0))
    fz = np.asarray(ch.normal_loads(d, 0.0, ay))
    np.testing.assert_allclose(fz - fz0, [-dfz_f, dfz_f, -dfz_r, dfz_r], rtol=1e-12)   # left wheels unload
    np.testing.assert_allclose(float(ch.roll_angle(d, ay)), phi, rtol=1e-13)
    # roll moment balance: sum Fz y = -(m a_y h_cg + m g (h_cg - h_ra) phi)
    np.testing.assert_allclose(np.sum(fz * np.asarray(d.y)), -(m * ay * p.h_cg + m * G * arm * phi), rtol=1e-12)
    # roll gradient ~6 deg/g (SPEC §6)
    assert 5.0 < float(ch.roll_angle(d, G)) * 180.0 / np.pi < 7.5
    # the paper's eq. A4 per-axle form is an option and shifts the balance
    da4 = ch.prepare(p.replace(load_transfer="paper_a4"))
    fz_a4 = np.asarray(ch.normal_loads(da4, 0.0, ay))
    k_f = m * 0.55 * p.h_rc_front / p.track_front + m * (p.h_cg - p.h_rc_front) * 0.3 * p.roll_stiffness / (
        p.track_front * (p.roll_stiffness - m * G * (p.h_cg - p.h_rc_front)))
    np.testing.assert_allclose(fz_a4[1] - fz0[1], k_f * ay, rtol=1e-12)
    assert abs(fz_a4[3] - fz[3]) > 10.0


def test_wheel_lift_redistributes_and_conserves(p, d):
    m = p.mass
    ays = jnp.linspace(0.0, 12.0, 241)
    fz = np.asarray(jax.jit(jax.vmap(lambda a: ch.normal_loads(d, 0.0, a)))(ays))     # one program, not op by op
    np.testing.assert_allclose(fz.sum(axis=1), m * G, rtol=1e-13)                   # total load always m g
    assert fz.min() >= 0.0
    lifted = fz[:, 2] == 0.0
    a_lift = float(ays[np.argmax(lifted)])
    assert 0.45 * G < a_lift < 0.75 * G                                               # inner rear lifts ~0.6 g
    # with one wheel lifted the roll moment still balances (until the front inner lifts too)
    both = (fz[:, 0] == 0.0) & lifted
    sel = lifted & ~both
    arm = p.h_cg - (p.h_rc_front + (p.h_rc_rear - p.h_rc_front) * 0.45)
    phi = np.asarray(jax.jit(ch.roll_angle)(d, ays))
    moment = -(m * np.asarray(ays) * p.h_cg + m * G * arm * phi)
    np.testing.assert_allclose((fz * np.asarray(d.y)).sum(axis=1)[sel], moment[sel], rtol=1e-12)
    # loads are continuous in a_y and have finite gradients everywhere, incl. at the lift point
    g = jax.jit(jax.vmap(jax.grad(lambda a: ch.normal_loads(d, 0.0, a)[3])))(ays)
    assert np.all(np.isfinite(np.asarray(g)))
    assert np.abs(np.diff(fz, axis=0)).max() < 0.05 * G * m * 0.5 / 4.0


def test_kinematics_frames_and_yaw_moment(d):
    vx, vy, r = 20.0, 0.5, 0.3
    vxb, vyb = (np.asarray(v) for v in ch.wheel_velocities(d, vx, vy, r))
    tf, lf, lr = 1.70, float(d.l_f), float(d.l_r)
    np.testing.assert_allclose(vxb, [vx - tf / 2 * r, vx + tf / 2 * r, vx - tf / 2 * r, vx + tf / 2 * r])  # SPEC §10
    np.testing.assert_allclose(vyb, [vy + lf * r, vy + lf * r, vy - lr * r, vy - lr * r])
    # wheel frame and back are inverse rotations; a wheel steered by delta sees the body velocity turned by -delta
    c, s = np.cos(0.2), np.sin(0.2)
    vxw, vyw = ch.to_wheel_frame(vxb, vyb, c, s)
    bx, by = ch.to_body_frame(vxw, vyw, c, s)
    np.testing.assert_allclose(bx, vxb, rtol=1e-14)
    np.testing.assert_allclose(by, vyb, rtol=1e-14)
    fxb, fyb = (float(x) for x in ch.to_body_frame(1000.0, 0.0, c, s))
    assert fxb == pytest.approx(1000.0 * c) and fyb == pytest.approx(1000.0 * s)     # SPEC §3.7 rotation
    # yaw moment: exactly 0 for left/right-equal forces; braking the left wheels yaws left (+); front lateral force
    # to the left yaws left, rear lateral force to the left yaws right
    assert float(ch.yaw_moment(d, jnp.array([123.4, 123.4, -7.7, -7.7]), jnp.zeros(4))) == 0.0
    assert float(ch.yaw_moment(d, jnp.array([-1000.0, 0.0, 0.0, 0.0]), jnp.zeros(4))) == pytest.approx(850.0)
    assert float(ch.yaw_moment(d, jnp.zeros(4), jnp.array([1.0, 1.0, 0.0, 0.0]))) == pytest.approx(2 * lf)
    assert float(ch.yaw_moment(d, jnp.zeros(4), jnp.array([0.0, 0.0, 1.0, 1.0]))) == pytest.approx(-2 * lr)
    # Ackermann: parallel by default; the inner (left, in a left turn) wheel steers more when enabled
    assert ch.steer_angles(d, 0.1) == (0.1, 0.1)
    da = ch.prepare(ch.resolve(ch.ChassisParams(ackermann=1.0)))
    dl, dr = ch.steer_angles(da, 0.1)
    assert float(dl) > 0.1 > float(dr)
    np.testing.assert_allclose(1 / np.tan(float(dr)) - 1 / np.tan(float(dl)), 1.70 / 3.67, rtol=0.02)


def test_aero_drag_smooth_and_odd(d):
    assert float(ch.aero_drag(d, 27.78)) == pytest.approx(0.5 * 1.2 * 1.5 * 27.78 ** 2)
    assert float(ch.aero_drag(d, -5.0)) == -float(ch.aero_drag(d, 5.0))
    g = jax.grad(lambda v: ch.aero_drag(d, v))
    assert float(g(0.0)) == 0.0 and np.isfinite(float(g(1e-9)))


def test_compliance_and_roll_steer_angles_signs_and_understeer(p):
    """Without compliance or roll steer the wheel angles are the steering's; each understeer-positive coefficient
    steers the front out of a left turn (a_y > 0) or the rear into it, and adds g*(e_rear - e_front) to K_us."""
    d0 = ch.prepare(p)
    ang = np.asarray(ch.wheel_angles(d0, 0.05, 3.0))
    d_l, d_r = ch.steer_angles(d0, 0.05)
    np.testing.assert_allclose(ang, [float(d_l), float(d_r), 0.0, 0.0], atol=1e-15)
    assert float(ch.steer_understeer(d0, G)) == 0.0
    m_f = float(p.mass) * float(p.weight_front)
    m_r = float(p.mass) - m_f
    cases = {"compliance_steer_front": (0, m_f), "compliance_steer_rear": (1, m_r),
             "roll_steer_front": (0, float(d0.roll_gain)), "roll_steer_rear": (1, float(d0.roll_gain))}
    for name, (axle, per_ay) in cases.items():
        c = 4e-6 if name.startswith("compliance") else 0.1
        d = ch.prepare(p.replace(**{name: c}))
        a = np.asarray(ch.wheel_angles(d, 0.05, 3.0)) - ang
        if axle == 0:
            assert a[0] == a[1] and a[0] == pytest.approx(-c * per_ay * 3.0, rel=1e-12) and a[0] < 0.0
            assert np.all(a[2:] == 0.0)
        else:
            assert a[2] == a[3] and a[2] == pytest.approx(c * per_ay * 3.0, rel=1e-12) and a[2] > 0.0
            assert np.all(a[:2] == 0.0)
        assert float(ch.steer_understeer(d, G)) == pytest.approx(G * c * per_ay, rel=1e-12)


def test_lift_lateral_acceleration_is_where_the_first_inner_wheel_unloads(p, d):
    ay = float(ch.lift_lateral_acceleration(d))
    fz = np.asarray(ch.normal_loads(d, 0.0, ay))
    assert fz.min() == pytest.approx(0.0, abs=1e-6 * fz.max())
    assert np.asarray(ch.normal_loads(d, 0.0, 0.98 * ay)).min() > 0.0
    stiff_front = ch.prepare(p.replace(roll_stiffness_front=0.55))
    assert float(ch.lift_lateral_acceleration(stiff_front)) > ay      # a stiffer front unloads the rear later


def test_presets_paper_and_pickup():
    """The paper preset is the parameter defaults; the pickup preset changes only documented body values and keeps
    the static settings, so both run in one compiled program."""
    base = ch.ChassisParams()
    assert ch.preset("paper", base) == base
    pick = ch.preset("pickup", base)
    assert set(ch.PRESETS) == {"paper", "pickup"}
    assert pick.load_transfer == base.load_transfer
    changed = {k for k in ch.PRESETS["pickup"]}
    for k in changed:
        assert getattr(pick, k) != getattr(base, k), k
    assert pick.mass == base.mass and pick.gvwr == base.gvwr
    assert ch.check(ch.resolve(pick)) == []
    with pytest.raises(ValueError, match="pickup"):
        ch.preset("sports car", base)
