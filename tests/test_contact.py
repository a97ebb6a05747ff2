"""Contact physics: sane forces from indentation and friction."""

import numpy as np
import pytest

from mtnet.geometry import transform
from mtnet.hand import Kinematics
from mtnet.sim.contact import ContactModel, ContactParams, sensor_max_force
from mtnet.sim.objects import ALL_OBJECTS, ObjectSpec, sample_object

MM = 1e-3


@pytest.fixture(scope="module")
def pad(robot_hand):
    kin = Kinematics(robot_hand)
    pos, normal, shear_u = kin.taxel_frames(np.zeros(robot_hand.n_joints))
    sensor = robot_hand.sensor_names.index("index_distal")
    idx = robot_hand.sensor_taxels(sensor)
    centre_taxel = idx[np.argmin(np.linalg.norm(pos[idx] - pos[idx].mean(0), axis=1))]
    return pos, normal, shear_u, sensor, centre_taxel


def press(robot_hand, pad, spec, depth, params=None, shift=np.zeros(3)):
    pos, normal, shear_u, _, c = pad
    model = ContactModel(robot_hand, [spec], params)
    centre = pos[c] + normal[c] * (spec.size[0] - depth) + shift
    return model, model.step(pos, normal, shear_u, [transform(None, centre)])


def test_zero_without_contact(robot_hand, pad):
    sphere = ObjectSpec("sphere", "sphere", (5 * MM,))
    for gap in (20 * MM, 0.3 * MM):
        _, f = press(robot_hand, pad, sphere, -gap)
        assert np.all(f == 0)
    pos, normal, shear_u, _, _ = pad
    model = ContactModel(robot_hand, [sphere])
    assert np.all(model.step(pos, normal, shear_u, [None]) == 0)


def test_force_grows_with_indentation(robot_hand, pad):
    sphere = ObjectSpec("sphere", "sphere", (5 * MM,))
    totals, peaks, areas = [], [], []
    for depth in np.linspace(0.1, 1.5, 8) * MM:
        _, f = press(robot_hand, pad, sphere, depth)
        assert (f[:, 0] >= 0).all()
        totals.append(f[:, 0].sum())
        peaks.append(np.linalg.norm(f, axis=1).max())
        areas.append((f[:, 0] > 1e-4).sum())
    assert np.all(np.diff(totals) > 0) and np.all(np.diff(peaks) > 0) and np.all(np.diff(areas) >= 0)
    # Hertz-like: doubling the depth gives more than double the total force
    _, f1 = press(robot_hand, pad, sphere, 0.5 * MM)
    _, f2 = press(robot_hand, pad, sphere, 1.0 * MM)
    assert f2[:, 0].sum() > 2.2 * f1[:, 0].sum()


def test_pressure_spreads_over_neighbours_as_a_bell(robot_hand, pad):
    pos, *_ , sensor, c = pad
    sphere = ObjectSpec("sphere", "sphere", (5 * MM,))
    spread_model, spread = press(robot_hand, pad, sphere, 0.6 * MM)
    _, raw = press(robot_hand, pad, sphere, 0.6 * MM, ContactParams(spread_radius=1e-6))
    assert np.isclose(spread[:, 0].sum(), raw[:, 0].sum(), rtol=1e-9)  # force conserved
    assert (spread[:, 0] > 1e-6).sum() > (raw[:, 0] > 1e-6).sum()  # reaches neighbours
    assert spread[:, 0].max() < raw[:, 0].max()  # and flattens the peak
    # smaller force further from the contact centre
    dist = np.linalg.norm(pos - pos[c], axis=1)
    on = robot_hand.taxel_sensor == sensor
    near = spread[on & (dist < 1.5 * MM), 0].mean()
    mid = spread[on & (dist > 2 * MM) & (dist < 3 * MM), 0].mean()
    far = spread[on & (dist > 4 * MM), 0].mean()
    assert near > mid > far >= 0
    # only the pressed sensor feels it
    assert np.all(spread[~on] == 0)


def test_shear_bounded_by_friction_stick_then_slip(robot_hand, pad):
    pos, normal, shear_u, _, c = pad
    mu = 0.4
    sphere = ObjectSpec("sphere", "sphere", (5 * MM,), friction=mu)
    model = ContactModel(robot_hand, [sphere])
    base = pos[c] + normal[c] * (5 * MM - 0.8 * MM)
    ratios = []
    for step in range(15):
        centre = base + shear_u[c] * step * 0.1 * MM  # slide along shear-u
        f = model.step(pos, normal, shear_u, [transform(None, centre)])
        shear = np.linalg.norm(f[:, 1:], axis=1)
        loaded = f[:, 0] > 1e-3
        assert np.all(shear[loaded] <= mu * f[:, 0][loaded] + 1e-9)
        ratios.append(shear[loaded].sum() / f[loaded, 0].sum())
        if step > 0:
            # the object drags the skin along its motion: positive shear-u
            assert f[:, 1].sum() > 0
    assert ratios[0] < 1e-12  # no shear before any sliding
    assert 0 < ratios[1] < mu * 0.9  # sticking: below the friction limit
    assert ratios[-1] > mu * 0.9  # slipping: at the friction cone


def test_sensor_contact_threshold(robot_hand, pad):
    sphere = ObjectSpec("sphere", "sphere", (5 * MM,))
    sensor = pad[3]
    model, light = press(robot_hand, pad, sphere, 0.05 * MM)
    peak = sensor_max_force(robot_hand, light)[sensor]
    assert 0 < peak < 0.05 and not model.sensor_contact(light).any()
    model, firm = press(robot_hand, pad, sphere, 1.0 * MM)
    state = model.sensor_contact(firm)
    assert state[sensor] and state.sum() == 1


@pytest.mark.parametrize("name", ALL_OBJECTS)
def test_every_object_class_is_a_valid_solid(name):
    spec, rot = sample_object(name, np.random.default_rng(0))
    mesh = spec.mesh()
    assert np.abs(spec.sdf(mesh.vertices)).max() < 2e-4  # surface on the zero set
    inside = mesh.vertices.mean(0) if name != "torus" else np.array([spec.size[0], 0, 0])
    assert spec.sdf(inside[None])[0] < 0
    assert spec.sdf(np.array([[1.0, 1.0, 1.0]]))[0] > 0.5
    assert np.allclose(rot @ rot.T, np.eye(3))


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(ALL_OBJECTS),
    seed=st.integers(0, 10_000),
    depth=st.floats(0.0, 2.0),
    slide=st.lists(st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6)), min_size=1, max_size=6),
)
def test_forces_are_sane_for_any_object_and_path(robot_hand, pad, name, seed, depth, slide):
    """Property: for any object, indentation and sliding path, normal forces are
    non-negative, shear stays inside the friction cone and nothing is NaN."""
    pos, normal, shear_u, sensor, c = pad
    spec, rot = sample_object(name, np.random.default_rng(seed))
    from mtnet.sim.episode import contact_height

    frame = np.stack([shear_u[c], np.cross(normal[c], shear_u[c]), normal[c]], axis=1)
    r = frame @ rot
    h0 = contact_height(spec, r, pos[robot_hand.taxel_sensor == sensor], pos[c], normal[c])
    model = ContactModel(robot_hand, [spec])
    offset = np.zeros(3)
    for du, dv in slide:
        offset += (du * shear_u[c] + dv * frame[:, 1]) * MM
        pose = transform(r, pos[c] + normal[c] * (h0 - depth * MM) + offset)
        f = model.step(pos, normal, shear_u, [pose])
        assert np.isfinite(f).all()
        assert (f[:, 0] >= -1e-12).all()
        shear = np.linalg.norm(f[:, 1:], axis=1)
        assert np.all(shear <= spec.friction * f[:, 0] + 1e-9)


def test_indentation_saturates_at_the_skin_thickness(robot_hand, pad):
    sphere = ObjectSpec("sphere", "sphere", (5 * MM,))
    _, deep = press(robot_hand, pad, sphere, 2.0 * MM)
    _, deeper = press(robot_hand, pad, sphere, 3.5 * MM)
    raw_cap = ContactParams().normal_stiffness * (ContactParams().max_indentation / MM) ** 1.5
    assert np.linalg.norm(deeper, axis=1).max() <= raw_cap * 1.01  # no taxel above the saturated reading
    assert deeper[:, 0].sum() > deep[:, 0].sum()  # a wider patch still feels more in total
