"""dspolicy._jax.to_device: NumPy arrays onto the device with the same values, and without compiling anything.

The oracle of the values is NumPy itself (the bytes and the dtype of the array put in); the oracle of "nothing
compiled" is JAX's own monitoring events, checked to count a compilation on a jitted function of a new shape.
"""

import numpy as np
import pytest

from dspolicy._jax import jax, to_device


@pytest.mark.parametrize("a", [
    np.linspace(-3.0, 7.0, 30).reshape(5, 6)[:, ::2],  # float64, not contiguous
    np.arange(12, dtype=np.float32).reshape(3, 4) / 7,
    np.arange(-5, 7, dtype=np.int64).reshape(2, 2, 3),
    np.array([True, False, True]),
    np.array(2.5),
    [[1.0, 2.0], [3.0, 4.0]],
], ids=["f64-strided", "f32", "i64", "bool", "0-d", "list"])
def test_to_device_keeps_shape_dtype_and_bytes(a):
    ref = np.asarray(a)
    out = to_device(a)
    assert isinstance(out, jax.Array)
    back = np.asarray(out)
    assert back.shape == ref.shape and back.dtype == ref.dtype
    assert np.ascontiguousarray(back).tobytes() == np.ascontiguousarray(ref).tobytes()


def test_a_jax_array_is_returned_as_it_is():
    x = to_device(np.ones(3))
    assert to_device(x) is x


def test_to_device_compiles_nothing_where_a_jitted_function_does(compile_events):
    shape = (37, 3, 5)  # a shape nothing else in the tests uses
    a = np.random.default_rng(0).normal(size=shape)
    assert compile_events(lambda: to_device(a).block_until_ready()) == []
    compiled = compile_events(lambda: jax.jit(lambda x: x * 2.0 + 1.0)(a).block_until_ready())
    assert compiled  # the listener sees a compilation when there is one


def test_a_numpy_array_changed_after_to_device_leaves_the_jax_array_as_it_was():
    """On a CPU ``jax.device_put`` keeps a large NumPy array's own buffer; to_device must not share it."""
    for n in (3, 1000, 1 << 17, 1 << 20):  # small ones are copied by JAX itself, large ones were shared
        a = np.zeros(n)
        out = to_device(a)
        a[0] = 5.0
        assert float(out[0]) == 0.0, n
