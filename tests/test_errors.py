"""The error contract of the world's public constructors: every refusal is a ``jaxnav.JaxnavError`` (so also
a ``ValueError``) whose message names the argument that was refused."""

from __future__ import annotations

import functools
import importlib
import math
import pkgutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import JaxnavError, MapError, maps
from jaxnav.env import check_scalars, split_obs, validate_params
from jaxnav.rewards import reward_weights

KEY = jax.random.PRNGKey(0)
INSIDE_BLOCK_C = (3.0, 11.0, 0.0)  # block C of the paper map covers [2, 4] x [10, 12]


@functools.lru_cache(maxsize=None)
def _paper():
    """The default (env, params), built once."""
    return jaxnav.make("paper")


def _step_with(action):
    """``jit(env.step)`` from the paper start with ``action``."""
    env, params = _paper()
    _, state = env.reset(KEY, params)
    return jax.jit(env.step)(KEY, state, jnp.asarray(action, jnp.float32), params)


def _step_with_raw(action):
    """``env.step`` from the paper start with ``action`` as given (not converted first)."""
    env, params = _paper()
    _, state = env.reset(KEY, params)
    return env.step(KEY, state, action, params)


def _map_with(**fields):
    """The paper map with some fields replaced (bypassing the constructors' checks)."""
    return _paper()[1].map.replace(**fields)


def _gym(**kwargs):
    """A GymnasiumNavEnv (gymnasium is a dev dependency)."""
    pytest.importorskip("gymnasium")
    from jaxnav.gymnasium_env import GymnasiumNavEnv

    return GymnasiumNavEnv(**kwargs)


def _gym_reset(options):
    """Reset a default GymnasiumNavEnv with ``options``."""
    return _gym().reset(seed=0, options=options)


def _gym_step(action):
    """One step of a freshly reset GymnasiumNavEnv."""
    env = _gym()
    env.reset(seed=0)
    return env.step(action)


def _brax(*args, **kwargs):
    """A BraxNavEnv (brax is a dependency)."""
    from jaxnav.wrappers import BraxNavEnv

    return BraxNavEnv(*args, **kwargs)


def _wrap_with_randomization():
    """``wrap_for_training`` asked for a domain randomisation it does not support."""
    from jaxnav.wrappers import wrap_for_training

    return wrap_for_training(_brax(), randomization_fn=lambda sys, rng: (sys, None))


def _path_hint_reset_without_field():
    """Reset a ``path_hint`` env with params that lack the path-distance field."""
    env, params = jaxnav.make("paper", path_hint=True)
    return env.reset(KEY, params.replace(path_distance=jnp.zeros((0, 0), jnp.float32)))


def _render(params):
    """``jaxnav.render.render`` of ``params``."""
    from jaxnav.render import render

    return render(params)


NAN = float("nan")

# (id, call, text the message must hold: the refused argument's name, and where useful what it got)
CASES = [
    # jaxnav.make: params, with types checked
    ("make-dt-negative", lambda: jaxnav.make("paper", dt=-0.1), ["dt must be > 0"]),
    ("make-dt-string", lambda: jaxnav.make("paper", dt="0.1"), ["dt must be a number", "'0.1'"]),
    ("make-dt-none", lambda: jaxnav.make("paper", dt=None), ["dt must be a number"]),
    ("make-dt-bool", lambda: jaxnav.make("paper", dt=True), ["dt must be a number"]),
    ("make-lidar-range-inf", lambda: jaxnav.make("paper", lidar_range=math.inf), ["lidar_range", "finite"]),
    ("make-random-start-prob", lambda: jaxnav.make("paper", random_start_prob=2), ["random_start_prob"]),
    ("make-min-linear-velocity", lambda: jaxnav.make("paper", min_linear_velocity=0.5), ["min_linear_velocity"]),
    ("make-max-wheel-speed", lambda: jaxnav.make("paper", max_wheel_speed=0), ["max_wheel_speed"]),
    ("make-max-steps-zero", lambda: jaxnav.make("paper", max_steps=0), ["max_steps must be a positive integer"]),
    ("make-max-steps-float", lambda: jaxnav.make("paper", max_steps=2.5), ["max_steps", "2.5"]),
    ("make-max-steps-string", lambda: jaxnav.make("paper", max_steps="300"), ["max_steps", "'300'"]),
    ("make-num-beams-zero", lambda: jaxnav.make("paper", num_beams=0), ["num_beams"]),
    ("make-num-beams-float", lambda: jaxnav.make("paper", num_beams=2.5), ["num_beams must be an integer", "2.5"]),
    ("make-num-beams-string", lambda: jaxnav.make("paper", num_beams="36"), ["num_beams must be an integer", "'36'"]),
    ("make-num-beams-bool", lambda: jaxnav.make("paper", num_beams=True), ["num_beams must be an integer"]),
    ("make-theta-error", lambda: jaxnav.make("paper", theta_error="foo"), ["theta_error", "'paper'", "'foo'"]),
    ("make-integrator", lambda: jaxnav.make("paper", integrator="rk4"), ["integrator", "'rk4'"]),
    ("make-target-frame", lambda: jaxnav.make("paper", target_frame="yes"), ["target_frame must be True or False"]),
    ("make-path-hint", lambda: jaxnav.make("paper", path_hint=1), ["path_hint must be True or False"]),
    ("make-validate", lambda: jaxnav.make("paper", validate="no"), ["validate must be True or False"]),
    # jaxnav.make: unknown options are named, with the accepted names (or the closest one)
    ("make-unknown-option", lambda: jaxnav.make("paper", foo=1), ["'foo'", "num_beams", "random_start_prob"]),
    ("make-misspelt-option", lambda: jaxnav.make("paper", randm_start_prob=0.5),
     ["'randm_start_prob'", "did you mean 'random_start_prob'"]),
    # jaxnav.make: poses
    ("make-target-none", lambda: jaxnav.make("paper", target=None),
     ["target must be a pose (x, y, theta): three finite numbers, got None"]),
    ("make-target-string", lambda: jaxnav.make("paper", target="x"), ["target must be a pose", "'x'"]),
    ("make-start-two-values", lambda: jaxnav.make("paper", start=(1.0, 2.0)), ["start must be a pose"]),
    ("make-start-nan", lambda: jaxnav.make("paper", start=(1.0, 2.0, NAN)), ["start must be a pose", "nan"]),
    ("make-start-in-obstacle", lambda: jaxnav.make("paper", start=INSIDE_BLOCK_C), ["start (3, 11)", "obstacle"]),
    ("make-target-off-map", lambda: jaxnav.make("paper", target=(30.0, 5.0, 0.0)), ["target (30, 5)", "outside"]),
    ("make-start-heading", lambda: jaxnav.make("paper", start=(15.0, 15.0, 7.0)), ["start heading 7"]),
    # jaxnav.make: rewards
    ("make-reward-name", lambda: jaxnav.make("paper", reward="XYZ"), ["unknown reward 'XYZ'", "RFAC"]),
    ("make-reward-misspelt", lambda: jaxnav.make("paper", reward="RFACC"), ["did you mean 'RFAC'"]),
    ("make-reward-term", lambda: jaxnav.make("paper", reward={"speed": 1.0}), ["unknown reward term", "speed"]),
    ("make-reward-weight", lambda: jaxnav.make("paper", reward={"avoid": "x"}), ["reward term 'avoid'", "'x'"]),
    ("make-reward-length", lambda: jaxnav.make("paper", reward=[1.0, 2.0]),
     [f"reward weights must be {len(jaxnav.REWARD_COMPONENTS)}"]),
    ("make-reward-none", lambda: jaxnav.make("paper", reward=None), ["reward must be", "None"]),
    # jaxnav.make: maps
    ("make-map-missing", lambda: jaxnav.make("no-such-map.yaml"), ["no-such-map.yaml", "file not found"]),
    ("make-map-type", lambda: jaxnav.make(42), ["a map is a name", "int"]),
    ("make-map-grid-dtype", lambda: jaxnav.make(_map_with(grid=jnp.zeros((250, 250), jnp.int32))),
     ["OccupancyMap.grid", "bool"]),
    ("make-map-resolution", lambda: jaxnav.make(_map_with(resolution=jnp.float32(-0.1))), ["OccupancyMap.resolution"]),
    ("make-map-origin", lambda: jaxnav.make(_map_with(origin=jnp.zeros(3, jnp.float32))), ["OccupancyMap.origin"]),
    ("make-map-boxes", lambda: jaxnav.make(_map_with(boxes=jnp.zeros((4, 3), jnp.float32))), ["OccupancyMap.boxes"]),
    # NavEnv itself
    ("navenv-num-beams", lambda: jaxnav.NavEnv(num_beams=-1), ["num_beams"]),
    ("navenv-random-starts", lambda: jaxnav.NavEnv(random_starts="x"), ["random_starts must be True or False"]),
    ("navenv-theta-error", lambda: jaxnav.NavEnv(theta_error=["paper"]), ["theta_error"]),
    # EnvParams validation on the host
    ("validate-dt", lambda: validate_params(_paper()[1].replace(dt=0.0)), ["dt must be > 0"]),
    ("validate-max-steps", lambda: validate_params(_paper()[1].replace(max_steps=2.5)), ["max_steps", "2.5"]),
    ("validate-not-params", lambda: validate_params("paper"), ["params must be jaxnav EnvParams"]),
    ("validate-target", lambda: validate_params(_paper()[1].replace(target=jnp.asarray(INSIDE_BLOCK_C))),
     ["target (3, 11)"]),
    ("validate-path-field", lambda: validate_params(
        _paper()[1].replace(reward_weights=jnp.asarray(reward_weights("PATH")))), ["path_distance"]),
    ("validate-path-field-shape", lambda: validate_params(
        _paper()[1].replace(path_distance=jnp.zeros((3, 3), jnp.float32))), ["path_distance has shape"]),
    ("check-scalars-type", lambda: check_scalars({"collision_distance": [0.5]}), ["collision_distance"]),
    # maps: constructors and loaders
    ("from-grid-ragged", lambda: maps.from_grid([[0, 1], [1]]), ["occupancy grid"]),
    ("from-grid-empty", lambda: maps.from_grid(np.zeros((0, 3), bool)), ["occupancy grid"]),
    ("from-grid-cells", lambda: maps.from_grid(np.array([["a", "b"]])), ["occupancy cells"]),
    ("from-grid-resolution", lambda: maps.from_grid(np.zeros((3, 3)), resolution="x"), ["resolution"]),
    ("from-grid-origin", lambda: maps.from_grid(np.zeros((3, 3)), origin="ab"), ["origin"]),
    ("from-grid-origin-nan", lambda: maps.from_grid(np.zeros((3, 3)), origin=(0.0, NAN)), ["origin"]),
    ("from-grid-capacity", lambda: maps.from_grid(np.zeros((3, 3)), box_capacity=2.5), ["box_capacity"]),
    ("from-array-flag", lambda: maps.from_array(np.zeros((3, 3)), top_row_first="no"), ["top_row_first"]),
    ("load-unknown-option", lambda: maps.load("paper", foo=1), ["'foo'", "resolution"]),
    ("load-misspelt-option", lambda: maps.load("empty", size=10.0), ["'size'", "did you mean 'size_m'"]),
    ("load-resolution", lambda: maps.load("paper", resolution="x"), ["resolution"]),
    ("load-bytes-path", lambda: maps.load(b"paper.yaml"), ["bytes"]),
    ("load-ascii-missing", lambda: maps.load_ascii("missing-map.txt"), ["missing-map.txt", "not found"]),
    ("load-image-flag", lambda: maps.load_image("any.png", unknown_as_occupied="x"), ["unknown_as_occupied"]),
    ("load-map-server-flag", lambda: maps.load_map_server("any.yaml", unknown_as_occupied=2),
     ["unknown_as_occupied"]),
    ("empty-map-size", lambda: maps.empty_map(size_m="x"), ["map size"]),
    ("paper-map-resolution", lambda: maps.paper_map(0.0), ["resolution"]),
    ("rasterize-rectangle", lambda: maps.rasterize_rectangles([(1.0, 2.0, 3.0)], 5.0, 0.1), ["rectangle"]),
    ("rasterize-size", lambda: maps.rasterize_rectangles([], "x", 0.1), ["map size"]),
    ("box-capacity", lambda: _paper()[1].map.with_box_capacity(2.5), ["capacity"]),
    ("check-pose-none", lambda: maps.check_pose(_paper()[1].map, None, "start"), ["start pose", "None"]),
    ("stack-types", lambda: maps.stack([1, 2]), ["OccupancyMaps"]),
    # maps.random_map
    ("random-map-key-none", lambda: maps.random_map(None), ["key must be a jax PRNG key"]),
    ("random-map-key-batch", lambda: maps.random_map(jax.random.split(KEY, 3)), ["key must be"]),
    ("random-map-shape-float", lambda: maps.random_map(KEY, shape=(2.5, 10)), ["shape"]),
    ("random-map-shape-string", lambda: maps.random_map(KEY, shape="ab"), ["shape"]),
    ("random-map-num-blocks", lambda: maps.random_map(KEY, num_blocks=2.5), ["num_blocks"]),
    ("random-map-min-cells", lambda: maps.random_map(KEY, min_block_cells="3"), ["min_block_cells"]),
    ("random-map-clear-radius", lambda: maps.random_map(KEY, clear_radius="x"), ["clear_radius"]),
    ("random-map-clear-radius-negative", lambda: maps.random_map(KEY, clear_radius=-1.0), ["clear_radius"]),
    ("random-map-keep-clear", lambda: maps.random_map(KEY, keep_clear=[(1.0,)]), ["keep_clear"]),
    ("random-map-keep-clear-string", lambda: maps.random_map(KEY, keep_clear="ab"), ["keep_clear"]),
    ("random-map-origin", lambda: maps.random_map(KEY, origin=(0.0,)), ["origin"]),
    # rewards
    ("reward-weights-name", lambda: reward_weights("XYZ"), ["unknown reward 'XYZ'"]),
    ("reward-weights-none", lambda: reward_weights(None), ["reward must be"]),
    ("reward-weights-bool-weight", lambda: reward_weights({"avoid": True}), ["reward term 'avoid'"]),
    ("reward-weights-nan", lambda: reward_weights([NAN] * len(jaxnav.REWARD_COMPONENTS)), ["reward weights"]),
    ("make-reward-empty", lambda: jaxnav.make("paper", reward={}), ["reward weights are all 0", "accomplish"]),
    ("make-reward-zeros", lambda: jaxnav.make("paper", reward=[0.0] * len(jaxnav.REWARD_COMPONENTS)),
     ["reward weights are all 0"]),
    ("make-map-boxes-nan", lambda: jaxnav.make(_map_with(boxes=_paper()[1].map.boxes.at[0, 0].set(NAN))),
     ["OccupancyMap.boxes must be finite"]),
    # reset_to: a pose is three numbers, whatever it is, also under jit (the shape is static)
    ("reset-to-four-numbers", lambda: _paper()[0].reset_to(jnp.zeros(4), _paper()[1]),
     ["pose must be three numbers (x, y, theta)", "(4,)"]),
    ("reset-to-two-numbers", lambda: _paper()[0].reset_to(jnp.zeros(2), _paper()[1]), ["pose must be", "(2,)"]),
    ("reset-to-batch", lambda: _paper()[0].reset_to(jnp.zeros((2, 3)), _paper()[1]), ["pose must be", "(2, 3)"]),
    ("reset-to-text", lambda: _paper()[0].reset_to("abc", _paper()[1]), ["pose must be", "'abc'"]),
    ("reset-to-under-jit", lambda: jax.jit(_paper()[0].reset_to)(jnp.zeros(4), _paper()[1]), ["pose must be"]),
    ("reset-to-episode-start", lambda: _paper()[0].reset_to(jnp.zeros(3), _paper()[1], episode_start=(1.0, 2.0)),
     ["episode_start must be three numbers"]),
    # the step and the observation
    ("step-action-text", lambda: _step_with_raw("ab"), ["action must be (2,) numbers (v, omega)", "'ab'"]),
    ("step-action-3", lambda: _step_with(jnp.zeros(3)), ["action must have shape (2,)", "(3,)"]),
    ("step-action-2x2", lambda: _step_with(jnp.zeros((2, 2))), ["action must have shape (2,)"]),
    ("split-obs", lambda: split_obs(jnp.zeros(15), target_frame=True), ["observation of length 15"]),
    ("path-hint-without-field", _path_hint_reset_without_field, ["path_hint", "path_distance"]),
    # the Gymnasium adapter: constructor, reset options, step
    ("gym-unknown-make-option", lambda: _gym(foo=1), ["'foo'"]),
    ("gym-render-mode", lambda: _gym(render_mode="human"), ["render_mode", "'human'"]),
    ("gym-params-without-env", lambda: _gym(params=_paper()[1]), ["params given without env"]),
    ("gym-reset-unknown-option", lambda: _gym_reset({"pos": [5.0, 20.0, 0.0]}),
     ["unknown reset option", "'pos'", "did you mean 'pose'"]),
    ("gym-reset-options-type", lambda: _gym_reset([("pose", (5.0, 20.0, 0.0))]), ["reset options must be a dict"]),
    ("gym-reset-pose-none", lambda: _gym_reset({"pose": None}), ["options['pose'] must be a pose", "None"]),
    ("gym-reset-pose-nan", lambda: _gym_reset({"pose": [5.0, NAN, 0.0]}), ["options['pose'] must be a pose"]),
    ("gym-reset-pose-in-obstacle", lambda: _gym_reset({"pose": INSIDE_BLOCK_C}), ["options['pose']", "obstacle"]),
    ("gym-reset-pose-near-obstacle", lambda: _gym_reset({"pose": (4.3, 11.0, 0.0)}),
     ["options['pose']", "0.300 m from an obstacle"]),
    ("gym-reset-pose-off-map", lambda: _gym_reset({"pose": [-3.0, 20.0, 0.0]}), ["options['pose']", "outside"]),
    ("gym-reset-pose-heading", lambda: _gym_reset({"pose": [5.0, 20.0, 7.0]}), ["options['pose'] heading"]),
    ("gym-step-action", lambda: _gym_step([1.0, 0.0, 0.0]), ["action must be 2 values"]),
    ("gym-step-action-text", lambda: _gym_step("go"), ["action must be 2 numbers"]),
    # the brax adapter
    ("brax-unknown-make-option", lambda: _brax(foo=1), ["'foo'"]),
    ("brax-make-option", lambda: _brax(num_beams=2.5), ["num_beams"]),
    ("brax-env-type", lambda: _brax(env="paper"), ["env must be a jaxnav NavEnv"]),
    ("brax-params-type", lambda: _brax(_paper()[0], params="paper"), ["params must be jaxnav EnvParams"]),
    ("brax-params-invalid", lambda: _brax(_paper()[0], _paper()[1].replace(dt=-1.0)), ["dt must be > 0"]),
    ("brax-options-with-env", lambda: _brax(_paper()[0], reward="RFAC"), ["jaxnav.make options ['reward']"]),
    ("brax-time-limit", lambda: _brax(time_limit="no"), ["time_limit must be True or False"]),
    ("brax-randomization", _wrap_with_randomization, ["randomization_fn"]),
    # render
    ("render-params", lambda: _render("paper"), ["params must be EnvParams"]),
]


@pytest.mark.parametrize("call, expected", [pytest.param(c, e, id=i) for i, c, e in CASES])
def test_refusals_are_jaxnav_errors_naming_the_argument(call, expected):
    """Each bad input is a JaxnavError (and a ValueError, as before), and its message names what was refused."""
    with pytest.raises(JaxnavError) as excinfo:
        call()
    assert isinstance(excinfo.value, ValueError)
    message = str(excinfo.value)
    for text in expected:
        assert text in message, f"{text!r} not in {message!r}"
    assert "\n" not in message  # one line: the CLI prints it as it is


def test_case_ids_are_unique():
    """Every case of the table runs (a duplicated id would hide one in reports)."""
    ids = [case[0] for case in CASES]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("value, kwargs, expected", [
    ("1", {}, "x must be a number, got '1' (str)"),
    (True, {}, "x must be a number"),
    (None, {}, "x must be a number"),
    (0.0, {}, "x must be a finite number > 0, got 0.0"),
    (-1, {"closed": True}, "x must be a finite number >= 0, got -1"),
    (math.inf, {}, "x must be a finite number > 0, got inf"),
    (math.nan, {"closed": True}, "x must be a finite number >= 0, got nan"),
])
def test_real_refuses_what_is_not_a_finite_number_above_low(value, kwargs, expected):
    """``errors.real``, the check behind the planner's and the time-to-go solver's real options, names the
    argument and the bound it missed."""
    with pytest.raises(JaxnavError) as excinfo:
        jaxnav.errors.real("x", value, 0.0, **kwargs)
    assert expected in str(excinfo.value)


def test_real_passes_numbers_as_floats():
    """Accepted values come back as Python floats; None only where allowed; the closed bound is included."""
    assert jaxnav.errors.real("x", np.int32(3), 0.0) == 3.0 and type(jaxnav.errors.real("x", 3, 0.0)) is float
    assert jaxnav.errors.real("x", 0, 0.0, closed=True) == 0.0
    assert jaxnav.errors.real("x", None, 0.0, allow_none=True) is None


def test_map_refusals_are_map_errors():
    """Refusals of a map or of a pose on it stay MapErrors (a JaxnavError), with the map's source named."""
    with pytest.raises(MapError, match="no-such-map.yaml: file not found"):
        jaxnav.make("no-such-map.yaml")
    with pytest.raises(MapError, match="random_map: num_blocks"):
        maps.random_map(KEY, num_blocks=2.5)


def test_jaxnav_error_is_a_value_error_with_a_consistent_mro():
    """JaxnavError derives from ValueError, and every error class the package defines on it (some also
    RuntimeErrors) has a consistent method resolution order with JaxnavError before ValueError."""
    assert issubclass(JaxnavError, ValueError) and JaxnavError.__mro__.index(ValueError) == 1
    for info in pkgutil.walk_packages(jaxnav.__path__, "jaxnav."):
        if not info.name.endswith("__main__"):
            importlib.import_module(info.name)

    def subclasses(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from subclasses(sub)

    found = {cls.__name__: cls for cls in subclasses(JaxnavError) if cls.__module__.startswith("jaxnav")}
    assert {"MapError", "ResetNeeded"} <= set(found)
    for cls in found.values():
        mro = cls.__mro__
        assert issubclass(cls, ValueError) and mro.index(JaxnavError) < mro.index(ValueError), cls
    from jaxnav.gymnasium_env import ResetNeeded

    assert issubclass(ResetNeeded, RuntimeError)  # as gymnasium's own "reset before step" errors are


def test_step_before_reset_is_named():
    """Stepping the Gymnasium env before its first reset is a JaxnavError (and a RuntimeError, as before)."""
    env = _gym()
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)") as excinfo:
        env.step(np.zeros(2, np.float32))
    assert isinstance(excinfo.value, JaxnavError)


def test_gymnasium_reset_refuses_what_make_refuses():
    """A reset pose is checked as jaxnav.make checks the start: the same poses are refused, with the same
    problem, and a pose make accepts starts an episode there."""
    for pose in (INSIDE_BLOCK_C, (4.3, 11.0, 0.0), (-3.0, 20.0, 0.0), (5.0, 20.0, -7.0)):
        with pytest.raises(MapError) as by_make:
            jaxnav.make("paper", start=pose)
        with pytest.raises(MapError) as by_reset:
            _gym_reset({"pose": pose})
        assert by_make.value.problem.replace("start", "options['pose']") == by_reset.value.problem
    jaxnav.make("paper", start=(5.0, 20.0, 0.0))
    obs, _ = _gym_reset({"pose": (5.0, 20.0, 0.0)})
    np.testing.assert_allclose(obs[:3], [5.0, 20.0, 0.0])


def test_validation_stays_off_the_traced_path():
    """Checks run where params are built, not in the step: params of different scalars stack and vmap
    through one compiled step, and a refusal inside a trace is a JaxnavError saying to check on the host."""
    env, _ = _paper()
    batch = [jaxnav.make("paper", dt=dt, max_steps=steps, collision_distance=c)[1]
             for dt, steps, c in ((0.1, 300, 0.5), (0.2, 50, 0.4), (0.05, 7, 0.6))]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *batch)
    traces = []

    def step(params):
        """Reset and one step, counting traces."""
        traces.append(1)
        _, state = env.reset(KEY, params)
        return env.step_env(KEY, state, jnp.asarray([1.0, 0.0]), params)

    out = jax.jit(jax.vmap(step))(stacked)
    assert len(traces) == 1
    for i, params in enumerate(batch):
        single = jax.jit(step)(params)
        np.testing.assert_array_equal(np.asarray(out[1].pose[i]), np.asarray(single[1].pose))
    with pytest.raises(JaxnavError, match="on the host"):
        jax.jit(lambda dt: check_scalars({"dt": dt}))(0.1)


# ----------------------------------------------------------------------------------------------
# The public API walked with wrong types and shapes: every refusal is a JaxnavError
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _small():
    """A task on a 12 m empty map, reset once: (env, params, obs, state)."""
    env, params = jaxnav.make(maps.empty_map(12.0), start=(3.0, 3.0, 0.0), target=(8.0, 8.0, 0.0))
    obs, state = env.reset(KEY, params)
    return env, params, obs, state


@functools.lru_cache(maxsize=None)
def _committed_policy():
    """The committed remedy policy."""
    return jaxnav.load_policy("remedy")


@functools.lru_cache(maxsize=None)
def _brax_small():
    """A BraxNavEnv of the small task and its first state."""
    from jaxnav.wrappers import BraxNavEnv

    env, params, _, _ = _small()
    brax_env = BraxNavEnv(env, params)
    return brax_env, brax_env.reset(KEY)


def _axes():
    """A matplotlib Axes on a figure of jaxnav's own (no pyplot)."""
    from jaxnav.render import figure

    return figure((2.0, 2.0), 50).add_subplot()


def _env(method, *args, **kwargs):
    """``NavEnv.<method>`` of the small task's env."""
    return getattr(_small()[0], method)(*args, **kwargs)


def _wrappers():
    """jaxnav.wrappers (brax is a dependency)."""
    from jaxnav import wrappers

    return wrappers


def _pictures():
    """jaxnav.render (matplotlib: the experiment extra, a dev dependency)."""
    from jaxnav import render

    return render


def _sac():
    """jaxnav.sac.train."""
    from jaxnav.sac import train

    return train


_P = lambda: _small()[1]  # noqa: E731 - the small task's params
_S = lambda: _small()[3]  # noqa: E731 - its reset state
_WRONG_STATE = lambda: _S().replace(pose=jnp.zeros(2))  # noqa: E731 - a state of the wrong shape

# Each public callable (qualified name) with calls that give it wrong types or shapes. test_the_walk_covers...
# below fails when a public function or method has no entry here.
WALK = {
    # jaxnav's top-level exports
    "jaxnav.make": [lambda: jaxnav.make(maps.empty_map(12.0), dt="0.1"), lambda: jaxnav.make(3.5),
                    lambda: jaxnav.make("paper", reward=7)],
    "jaxnav.validate_params": [lambda: validate_params(None), lambda: validate_params(_P().replace(dt="x"))],
    "jaxnav.load_policy": [lambda: jaxnav.load_policy(123), lambda: jaxnav.load_policy(["remedy"])],
    "jaxnav.NavEnv": [lambda: jaxnav.NavEnv(num_beams="36"), lambda: jaxnav.NavEnv(integrator=None)],
    "jaxnav.EnvParams": [lambda: _env("reset", KEY, jaxnav.EnvParams(map="paper")),
                         lambda: validate_params(_P().replace(start=jnp.zeros(2)))],
    "jaxnav.EnvState": [lambda: _env("step", KEY, _WRONG_STATE(), jnp.zeros(2), _P()),
                        lambda: _env("get_obs", _S().replace(ranges=jnp.zeros(5)), _P())],
    "jaxnav.OccupancyMap": [lambda: jaxnav.make(jaxnav.OccupancyMap(grid=np.zeros((3, 3)), boxes=np.zeros((1, 4)),
                                                                     resolution=np.float32(0.1),
                                                                     origin=np.zeros(2, np.float32)))],
    # the env's methods
    "NavEnv.default_params": [lambda: _env("default_params", "paper")],
    "NavEnv.reset": [lambda: _env("reset", 0, _P()), lambda: _env("reset", KEY, "paper"),
                     lambda: _env("reset", jax.random.split(KEY, 2), _P())],
    "NavEnv.reset_env": [lambda: _env("reset_env", KEY, None), lambda: _env("reset_env", "key", _P())],
    "NavEnv.reset_to": [lambda: _env("reset_to", jnp.zeros(4), _P()), lambda: _env("reset_to", [[1, 2, 3]], _P()),
                        lambda: _env("reset_to", None, _P())],
    "NavEnv.random_start": [lambda: _env("random_start", None, _P()), lambda: _env("random_start", KEY, 1.0)],
    "NavEnv.scan": [lambda: _env("scan", jnp.zeros(2), _P()), lambda: _env("scan", "x", _P())],
    "NavEnv.get_obs": [lambda: _env("get_obs", "state", _P()), lambda: _env("get_obs", _S(), None)],
    "NavEnv.observation_terms": [lambda: _env("observation_terms", jnp.zeros(2), jnp.zeros(3), _P()),
                                 lambda: _env("observation_terms", jnp.zeros(3), "start", _P())],
    "NavEnv.split_obs": [lambda: _env("split_obs", jnp.zeros(47)), lambda: _env("split_obs", "x"),
                         lambda: _env("split_obs", 1.0)],
    "NavEnv.step": [lambda: _env("step", KEY, _S(), "ab", _P()), lambda: _env("step", 0, _S(), jnp.zeros(2), _P()),
                    lambda: _env("step", KEY, "state", jnp.zeros(2), _P()),
                    lambda: _env("step", KEY, _S(), jnp.zeros(2), "params"),
                    lambda: jax.jit(_small()[0].step)(KEY, _S(), jnp.zeros((1, 2)), _P())],
    "NavEnv.step_env": [lambda: _env("step_env", None, _S(), ["a", "b"], _P()),
                        lambda: _env("step_env", None, _S(), jnp.zeros(3), _P()),
                        lambda: _env("step_env", "key", _S(), jnp.zeros(2), _P())],
    "NavEnv.step_terms": [lambda: _env("step_terms", jnp.zeros(2), jnp.zeros(3), _P(), before=None, after=None,
                                       min_range=0.0, v=0.0, omega=0.0, reached=False, failed=False)],
    # a trained policy's methods
    "Policy.act": [lambda: _committed_policy().act(jnp.zeros(5)), lambda: _committed_policy().act("obs"),
                   lambda: jax.jit(jax.vmap(_committed_policy().act))(jnp.zeros((3, 46)))],
    "Policy.episode": [lambda: _committed_policy().episode((1.0, 2.0)), lambda: _committed_policy().episode("x"),
                       lambda: _committed_policy().episode((1.0, NAN, 0.0))],
    # render
    "render.render": [lambda tmp: _pictures().render(_P(), path=tmp), lambda: _pictures().render(_P(), poses="ab"),
                      lambda: _pictures().render(_P(), dpi="x"), lambda: _pictures().render(_P(), figsize=(1.0,)),
                      lambda tmp: _pictures().render(_P(), path=tmp / "missing" / "scene.png")],
    "render.draw": [lambda: _pictures().draw("axes", _P()), lambda: _pictures().draw(_axes(), _P(), trajectory="ab"),
                    lambda: _pictures().draw(_axes(), _P(), show_start="yes")],
    "render.animate": [lambda tmp: _pictures().animate(_P(), np.zeros((3, 3)), tmp),
                       lambda tmp: _pictures().animate(_P(), np.zeros((3, 3)), tmp / "a.gif", fps="x"),
                       lambda tmp: _pictures().animate(_P(), np.zeros((3, 3)), tmp / "a.gif", max_frames=0),
                       lambda tmp: _pictures().animate(_P(), np.zeros((3, 3)), tmp / "a.gif", ranges="ab"),
                       lambda: _pictures().animate(_P(), np.zeros((3, 3)), 5)],
    "render.beam_segments": [lambda: _pictures().beam_segments("x", np.zeros(4)),
                             lambda: _pictures().beam_segments(np.zeros((2, 3)), np.zeros((3, 4)))],
    # the trainer's configuration
    "SACConfig": [lambda: _sac().SACConfig(episodes="abc"), lambda: _sac().SACConfig(episodes=2.5),
                  lambda: _sac().SACConfig(hidden=5), lambda: _sac().SACConfig(hidden="ab"),
                  lambda: _sac().SACConfig(learning_starts="x"), lambda: _sac().SACConfig(batch_size=None)],
    "SACHyperparams.validate": [lambda: _sac().SACHyperparams(gamma="x").validate(),
                                lambda: _sac().SACHyperparams(actor_lr=-1.0).validate(),
                                lambda: _sac().SACHyperparams(tau=[0.5, 2.0]).validate()],
    # the adapters (the Gymnasium adapter has its own cases above)
    "BraxNavEnv": [lambda: _wrappers().BraxNavEnv(env="paper"), lambda: _wrappers().BraxNavEnv(time_limit="no")],
    "BraxNavEnv.reset": [lambda: _brax_small()[0].reset(0), lambda: _brax_small()[0].reset("x")],
    "BraxNavEnv.step": [lambda: _brax_small()[0].step("state", jnp.zeros(2)),
                        lambda: _brax_small()[0].step(_brax_small()[1], "ab"),
                        lambda: _brax_small()[0].step(_brax_small()[1], jnp.zeros(3))],
    "NavEpisodeWrapper": [lambda: _wrappers().NavEpisodeWrapper("x", 10, 1),
                          lambda: _wrappers().NavEpisodeWrapper(_brax_small()[0], "x", 1)],
    "NavEpisodeWrapper.step": [lambda: _wrappers().NavEpisodeWrapper(_brax_small()[0], 10, 1).step("s", jnp.zeros(2))],
    "wrap_for_training": [lambda: _wrappers().wrap_for_training("x"),
                          lambda: _wrappers().wrap_for_training(_brax_small()[0], episode_length="x")],
    "LogWrapper": [lambda: _wrappers().LogWrapper("x")],
    "LogWrapper.reset": [lambda: _wrappers().LogWrapper(_small()[0]).reset(0, _P())],
    "LogWrapper.step": [lambda: _wrappers().LogWrapper(_small()[0]).step(KEY, _S(), jnp.zeros(2), _P()),
                        lambda: (lambda w: w.step(KEY, w.reset(KEY, _P())[1], "ab", _P()))(
                            _wrappers().LogWrapper(_small()[0]))],
    "LogEnvState": [lambda: _wrappers().LogWrapper(_small()[0]).step(
        KEY, _wrappers().LogEnvState(_WRONG_STATE(), *(jnp.zeros(()),) * 5), jnp.zeros(2), _P())],
    "register_gymnasium": [lambda: _wrappers().register_gymnasium(123)],
}


def _walk_cases():
    """(id, call) for every call of WALK."""
    return [pytest.param(call, id=f"{name}-{i}") for name, calls in WALK.items() for i, call in enumerate(calls)]


@pytest.mark.parametrize("call", _walk_cases())
def test_the_public_api_refuses_wrong_types_and_shapes_with_a_jaxnav_error(call, tmp_path):
    """docs/environment.md's promise, for every public function: a wrong type or shape is a JaxnavError (a
    ValueError) with a one-line message, never a TypeError, AttributeError or a failure inside jax or flax."""
    with pytest.raises(JaxnavError) as excinfo:
        call(tmp_path) if call.__code__.co_argcount else call()
    assert isinstance(excinfo.value, ValueError) and "\n" not in str(excinfo.value), str(excinfo.value)


def _public_callables() -> set[str]:
    """The qualified names the walk must cover: jaxnav's callable exports, the public methods of NavEnv,
    Policy, the brax adapter and the logger, render's functions, SACConfig and SACHyperparams.validate, and the
    adapters' callables (the Gymnasium adapter's are CASES' above)."""
    import inspect

    from jaxnav.policy import Policy

    names = {f"jaxnav.{n}" for n in jaxnav.__all__ if callable(getattr(jaxnav, n)) and not inspect.ismodule(
        getattr(jaxnav, n)) and not (inspect.isclass(getattr(jaxnav, n)) and issubclass(getattr(jaxnav, n),
                                                                                         Exception))}

    def methods(cls, prefix):
        """The public methods ``cls`` defines (flax.struct's generated ``replace`` is dataclasses.replace)."""
        return {f"{prefix}.{n}" for n, v in vars(cls).items() if not n.startswith("_") and n != "replace"
                and (inspect.isfunction(v) or isinstance(v, staticmethod))}

    wrappers = _wrappers()
    names |= methods(jaxnav.NavEnv, "NavEnv") | methods(Policy, "Policy")
    names |= {f"render.{n}" for n in _pictures().__all__ if inspect.isfunction(getattr(_pictures(), n))} - {
        "render.figure"}
    names |= {"SACConfig", "SACHyperparams.validate"}
    adapters = {n for n in wrappers.__all__ if n != "GymnasiumNavEnv" and callable(getattr(wrappers, n))}
    names |= adapters
    for n in adapters:
        if inspect.isclass(getattr(wrappers, n)):
            names |= methods(getattr(wrappers, n), n)
    return names


def test_the_walk_covers_the_public_api():
    """Every public callable has calls in WALK (a new one without them fails here), and WALK names no other."""
    public = _public_callables()
    assert public - set(WALK) == set(), "public callables without wrong-input calls in WALK"
    assert set(WALK) - public == set(), "WALK names callables that are not public"
