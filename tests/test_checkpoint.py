"""flowps_jax.checkpoint: bitwise round-trips of a training-like state, and clear errors."""

import glob
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import struct

from flowps_jax import checkpoint as ck


@struct.dataclass
class _State:
    epoch: jax.Array
    key: jax.Array
    params: dict
    opt_state: optax.OptState
    buffer: tuple


def _state(seed: int) -> _State:
    """A state with the leaf kinds of a TrainState: typed key, ints, floats, optax NamedTuples."""

    @jax.jit
    def make(key):
        k1, k2, k3 = jax.random.split(key, 3)
        params = {"w": jax.random.normal(k1, (5, 3)), "b": jax.random.normal(k2, (3,))}
        opt = optax.adam(1e-3)
        opt_state = opt.init(params)
        grads = jax.tree.map(jnp.ones_like, params)
        _, opt_state = opt.update(grads, opt_state, params)
        buffer = (jax.random.uniform(k3, (7, 2)), jnp.arange(7, dtype=jnp.int32), jnp.ones(7, bool))
        return _State(jnp.asarray(seed, jnp.int32), jax.random.fold_in(key, 1), params, opt_state, buffer)

    return make(jax.random.key(seed))


def _same(a, b) -> bool:
    def eq(x, y):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        return x.dtype == y.dtype and x.shape == y.shape and bool(np.array_equal(np.asarray(x), np.asarray(y)))

    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        jax.tree.leaves(jax.tree.map(eq, a, b)))


def test_round_trip_is_bitwise_and_keeps_types(tmp_path):
    state = _state(3)
    config = {"target": "gmm", "box": (1.0, 2.0), "n": 3}
    with ck.Checkpointer(tmp_path) as c:
        c.save(10, state, config)
        restored, cfg = c.restore(jax.eval_shape(lambda: state))
    assert _same(state, restored)
    assert isinstance(restored, _State)
    assert isinstance(restored.opt_state[0], optax.ScaleByAdamState)
    assert jax.dtypes.issubdtype(restored.key.dtype, jax.dtypes.prng_key)
    assert cfg == {"target": "gmm", "box": [1.0, 2.0], "n": 3}
    # the restored key drives jitted code exactly like the original
    draw = jax.jit(lambda k: jax.random.normal(k, (4,)))
    np.testing.assert_array_equal(draw(state.key), draw(restored.key))


def test_latest_step_and_max_to_keep(tmp_path):
    assert ck.latest_step(tmp_path) is None
    with ck.Checkpointer(tmp_path, max_to_keep=2) as c:
        for step in (2, 4, 6):
            c.save(step, _state(step), {"a": 1})
        assert c.steps() == [4, 6]
    assert ck.latest_step(tmp_path) == 6
    with ck.Checkpointer(tmp_path, read_only=True) as c:
        restored, _ = c.restore(jax.eval_shape(lambda: _state(0)), step=4)
    assert _same(restored, _state(4))


def test_missing_checkpoint_errors(tmp_path):
    with pytest.raises(ck.CheckpointError, match="no checkpoint directory"):
        ck.restore_config(tmp_path / "nothing")
    with ck.Checkpointer(tmp_path) as c:
        with pytest.raises(ck.CheckpointError, match="no checkpoint in"):
            c.restore(jax.eval_shape(lambda: _state(0)))
        c.save(1, _state(1), {"a": 1})
        with pytest.raises(ck.CheckpointError, match="no checkpoint of step 5"):
            c.restore_config(5)


# orbax's failed restore leaves tensorstore callbacks on a closed event loop; pytest
# swaps sys.unraisablehook per test, so checkpoint.py's filter may miss late ones.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_corrupted_state_is_a_checkpoint_error(tmp_path):
    with ck.Checkpointer(tmp_path) as c:
        c.save(1, _state(1), {"a": 1})
    files = [f for f in glob.glob(str(tmp_path / "checkpoints/1/state/**/d/*"), recursive=True) if os.path.isfile(f)]
    assert files
    for f in files:
        with open(f, "wb") as fh:
            fh.write(b"not a checkpoint")
    with ck.Checkpointer(tmp_path, read_only=True) as c:
        with pytest.raises(ck.CheckpointError, match="state of checkpoint .*/1 is unreadable"):
            c.restore(jax.eval_shape(lambda: _state(0)))


def test_corrupted_config_is_a_checkpoint_error(tmp_path):
    with ck.Checkpointer(tmp_path) as c:
        c.save(1, _state(1), {"a": 1})
    with open(tmp_path / "checkpoints/1/config/metadata", "w") as fh:
        fh.write("{broken")
    with pytest.raises(ck.CheckpointError, match="config of checkpoint .*/1 is unreadable"):
        ck.restore_config(tmp_path)


def test_structure_or_shape_mismatch_is_named(tmp_path):
    state = _state(1)
    with ck.Checkpointer(tmp_path) as c:
        c.save(1, state, {"a": 1})
        wider = state.replace(params={"w": jnp.zeros((5, 4)), "b": jnp.zeros(3)})
        with pytest.raises(ck.CheckpointError, match=r"/1 holds shape \[5, 3\] at params/w where the trainer "
                           r"expects \[5, 4\]$"):
            c.restore(jax.eval_shape(lambda: wider))


def test_earlier_rq_spline_layout_is_named(tmp_path):
    # an rq-spline conditioner output of D (3K + 1) = 3 * 25 columns, where 3 * 23 are expected
    old = {"coupling": {"out": {"w": jnp.zeros((4, 16, 75)), "b": jnp.zeros((4, 75))}}}
    new = {"coupling": {"out": {"w": jnp.zeros((4, 16, 69)), "b": jnp.zeros((4, 69))}}}
    with ck.Checkpointer(tmp_path) as c:
        c.save(1, old, {"a": 1})
        with pytest.raises(ck.CheckpointError, match=(
                r"holds shape \[4, 75\] at coupling/out/b where the trainer expects \[4, 69\]: an rq-spline flow "
                r"saved with the earlier 25 conditioner outputs per dimension, 23 now .*legacy_edge_slope_columns\(3, 8\)")):
            c.restore(jax.eval_shape(lambda: new))


def test_check_config():
    ck.check_config({"a": 1, "b": (1, 2)}, {"a": 1, "b": [1, 2]})
    ck.check_config({"a": 1, "epochs": 5}, {"a": 1, "epochs": 9}, ignore=("epochs",))
    with pytest.raises(ck.ConfigMismatchError, match=r'holds a run of another configuration: a=1 there, 2 requested'):
        ck.check_config({"a": 1}, {"a": 2})
    with pytest.raises(ck.ConfigMismatchError, match=r"c=\"<unset>\" there"):
        ck.check_config({"a": 1}, {"a": 1, "c": 0})
    with pytest.raises(ValueError, match="not JSON-serialisable"):
        ck.normalise_config({"a": object()})
