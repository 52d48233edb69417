"""The step as components: the vehicle's vector field, the controller, actuator and contact
carries, the metric observers, and one runner over road sources.

Physics is checked elsewhere against independent references (reference_model.py, the
closed forms of test_frf.py and test_actuator.py). Here: the structure those checks rely
on — the abstract/final rule, the step integrating the vehicle's own vector field and the
frequency response linearising that same function, observers chosen by the metrics
asked for, and the runner giving the same answer over every way of reading a road.
"""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from jaxsus import _observers, _simulate, _step, frf
from jaxsus.contacts import AbstractContact
from jaxsus.controllers import AbstractController
from jaxsus.vehicles import AbstractVehicle


def _subclasses(base):
    out, todo = [], [base]
    while todo:
        c = todo.pop()
        for s in c.__subclasses__():
            if s.__module__.startswith("jaxsus"):
                out.append(s)
                todo.append(s)
    return out


@pytest.mark.parametrize("base", [AbstractController, AbstractContact, AbstractVehicle,
                                  _observers.AbstractObserver], ids=lambda b: b.__name__)
def test_abstract_final_rule(base):
    """equinox's rule: a class is abstract or final, and only abstract methods are
    overridden (no concrete method of a base class is replaced in a subclass)."""
    for cls in _subclasses(base):
        for klass in cls.__mro__[1:]:
            if not issubclass(klass, base):
                continue
            for name, attr in vars(klass).items():
                if name.startswith("__") or not inspect.isfunction(attr):
                    continue
                if getattr(attr, "__isabstractmethod__", False):
                    continue
                assert vars(cls).get(name, attr) is attr, (
                    f"{cls.__name__}.{name} overrides the concrete {klass.__name__}.{name}")


def test_the_step_integrates_the_vehicles_vector_field(soil):
    """One RK4 period written out by hand over `vehicle.vector_field` (the contact's W at
    every stage, the held force of a passive car: 0) is the step's period."""
    model = jaxsus.Model(terrain=soil)
    veh, dt = model.vehicle, float(model.dt)
    st = jaxsus.init_state(model, jnp.zeros(()))
    y = tuple(x + d for x, d in zip(st.y, (0.01, -0.2, 0.004, 0.3)))
    st = st._replace(y=y)
    z_r = jnp.asarray(0.002)

    @jax.jit  # one program for the four stages (run eagerly, each compiled its own loops)
    def f(y):
        W, _ = jaxsus.soft_contact(veh.tire_compression(y, z_r), veh.tire, soil)
        return jnp.stack(veh.vector_field(y, 0.0, W))

    y0 = jnp.stack(y)
    k1 = f(tuple(y0))
    k2 = f(tuple(y0 + 0.5 * dt * k1))
    k3 = f(tuple(y0 + 0.5 * dt * k2))
    k4 = f(tuple(y0 + dt * k3))
    expect = y0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    new, obs = jaxsus.step(model, st, z_r)
    np.testing.assert_allclose(np.asarray(new.y), np.asarray(expect), rtol=1e-12, atol=1e-15)
    assert float(obs.a_s) == pytest.approx(float(k1[1]), rel=1e-12)


def test_the_frequency_response_linearises_the_same_vector_field(soil):
    """frf's A and B are the Jacobians of the vehicle's vector field with the exact
    contact and the controller's force (central differences here, jacfwd there)."""
    model = jaxsus.Model(terrain=soil, controller=jaxsus.LQR.design(jaxsus.Vehicle()))
    lin = jaxsus.linearise(model)
    rest = frf.rest_state(model)
    veh = model.vehicle

    @jax.jit  # one program for the ten evaluations (eagerly, each compiled its own loops)
    def g_jit(y, z_r):
        dev = jaxsus.Deviation(z_s=y[0] - rest.rest[0], v_s=y[1], z_u=y[2] - rest.rest[2],
                               v_u=y[3], z_r=z_r)
        F = model.controller.force(veh, dev, rest.memory)
        W, _ = jaxsus.soft_contact(veh.tire_compression(tuple(y), z_r), veh.tire, soil)
        return jnp.stack(veh.vector_field(tuple(y), F, W))

    def g(y, z_r):
        return np.asarray(g_jit(jnp.asarray(y), jnp.asarray(z_r, jnp.float64)))

    y0 = np.asarray(jnp.stack(rest.y))
    h = 1e-7
    A = np.stack([(g(y0 + h * e, 0.0) - g(y0 - h * e, 0.0)) / (2 * h) for e in np.eye(4)], 1)
    B = (g(y0, h) - g(y0, -h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(lin.A), A, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(lin.B), B, rtol=1e-6, atol=1e-6)


def test_observers_are_chosen_by_the_metrics_asked_for():
    model = jaxsus.Model()
    f64 = jnp.float64
    kinds = lambda names: [type(o).__name__ for o in _observers.observers_for(  # noqa: E731
        names, model, f64)]
    assert kinds(jaxsus.CORE_METRICS) == ["Moments", "Peak"]
    assert kinds(("vdv_body_acc",)) == ["Comfort"]
    assert kinds(("peak_susp_defl",)) == ["Peak"]
    # The Wk filter's coefficients are the observer's, not scan state: the carry is its
    # 8 delays and 2 sums only.
    comfort = _observers.observers_for(("wk_rms_body_acc",), model, f64)
    st = jaxsus.init_state(model, jnp.zeros(()), comfort)
    assert len(jax.tree.leaves(st.observers)) == 10


def test_a_selection_runs_only_its_observers(iso_c_roads):
    """Metrics left out come back None, and those asked for equal the full run's."""
    model = jaxsus.Model(controller=jaxsus.VIC())
    full = jaxsus.simulate(model, iso_c_roads).metrics
    part = jaxsus.simulate(model, iso_c_roads, metrics=("vdv_body_acc", "rms_force")).metrics
    assert part.names == ("rms_force", "vdv_body_acc")
    for k in part.names:
        np.testing.assert_allclose(getattr(part, k), getattr(full, k), rtol=1e-12)  # rounding
    # no comfort metric asked for: no Wk filter among the observers, and none in the state
    obs = _step.default_observers(model, jnp.float64, jaxsus.CORE_METRICS)
    assert not any(isinstance(o, _observers.Comfort) for o in obs)
    st, ob = _step.step(model, _step.init_state(model, jnp.zeros(()), obs), jnp.zeros(()),
                        observers=obs)
    assert ob.a_w is None and len(st.observers) == len(obs)


@pytest.fixture(scope="module")
def whole_road_run(soil):
    """One ISO D road, its model and the runner's metrics and trajectory reading it whole:
    computed (and its scan compiled) once for every segment length below."""
    road = jaxsus.generate_roads(5, jaxsus.iso_road("D", 15.0), 1, 2000, 1e-3)[0]
    model = _simulate.cast_model(jaxsus.Model(terrain=soil, controller=jaxsus.VIC()),
                                 road.dtype)
    ref, ref_obs = _simulate.metrics_of(model, _simulate.array_source(road), 2000, road[0],
                                        trajectory=True)
    return road, model, ref, ref_obs


@pytest.mark.parametrize("segment", [None, 250, 333, 2000])
def test_the_runner_reads_a_road_in_any_segments_alike(segment, whole_road_run):
    """One road read whole, in segments that divide it and in segments that do not (a
    shorter last one), with and without remat: the same metrics and trajectory."""
    road, model, ref, ref_obs = whole_road_run
    for remat in (False, True):
        m, obs = _simulate.metrics_of(model, _simulate.array_source(road), 2000, road[0],
                                      segment=segment, trajectory=True, remat=remat)
        for k in m.names:
            np.testing.assert_allclose(getattr(m, k), getattr(ref, k), rtol=1e-13, err_msg=k)
        np.testing.assert_allclose(obs.a_s, ref_obs.a_s, rtol=1e-12, atol=1e-12)
        assert obs.a_s.shape == (2000,)


def test_monte_carlo_streams_through_the_same_runner(soil):
    """A stream source and an array source of the same realisation give the same metrics:
    Monte Carlo has no loop of its own."""
    from jaxsus import montecarlo as mc

    road, dt = jaxsus.iso_road("C", 20.0), jnp.asarray(1e-3)
    key = jax.random.PRNGKey(4)
    model = _simulate.cast_model(jaxsus.Model(terrain=soil, controller=jaxsus.VIC()),
                                 jnp.float64)
    z = jaxsus.generate_roads(key, road, 3, 1500, 1e-3)[2]
    a, _ = _simulate.metrics_of(model, _simulate.array_source(z), 1500, z[0], segment=400)
    b, _ = _simulate.metrics_of(model, mc.stream_source(road, key, 2, dt, jnp.float64), 1500,
                                jnp.zeros(()), segment=400)
    for k in a.names:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=1e-12, err_msg=k)


def test_components_carry_their_own_state(soil):
    """State holds the physics and the components' carries: actuator (applied force),
    controller memory, contact warm start, observers."""
    model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC(),
                         actuator=jaxsus.Actuator(bandwidth_hz=10.0))
    st = jaxsus.init_state(model, jnp.zeros(()))
    assert st._fields == ("y", "rest", "z_r0", "actuator", "memory", "contact", "observers")
    st = st._replace(y=(st.y[0], st.y[1] + 0.2, st.y[2], st.y[3]))  # the body moving up
    new, obs = jaxsus.step(model, st, jnp.asarray(0.01))
    assert float(st.actuator) == 0.0 and float(new.actuator) != 0.0  # the lag moved
    assert float(new.memory) == pytest.approx(abs(float(obs.a_s)), rel=1e-15)  # VIC's |a_s|
    assert jax.tree.structure(new) == jax.tree.structure(st)
