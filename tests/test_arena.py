"""The arena of the native step's arrays: shapes, dtypes, values and alignment of what it hands out, arrays
that never overlap, and buffers that grow when one is full."""

import numpy as np
import pytest

from ltvmpc import ConfigurationError
from ltvmpc.arena import ALIGN, Arena


def address(a):
    return a.__array_interface__["data"][0]


def test_arrays_have_the_requested_shape_dtype_and_values_and_never_overlap():
    ar = Arena(chunk=4096)
    made = [ar.zeros(3), ar.empty((2, 5), np.int64), ar.array([[1.5, 2.5]]), ar.array(np.arange(7), np.int32),
            ar.zeros((0, 4)), ar.array([1, 2, 3], np.uint64), ar.zeros(1)]
    assert [a.shape for a in made] == [(3,), (2, 5), (1, 2), (7,), (0, 4), (3,), (1,)]
    assert [a.dtype for a in made] == [np.float64, np.int64, np.float64, np.int32, np.float64, np.uint64,
                                       np.float64]
    np.testing.assert_array_equal(made[2], [[1.5, 2.5]])
    np.testing.assert_array_equal(made[3], np.arange(7))
    assert all(a.flags.c_contiguous and a.flags.writeable for a in made)
    assert all(address(a) % ALIGN == 0 for a in made)
    for i, a in enumerate(made):  # writing every array leaves every other one as it was
        before = [b.copy() for b in made]
        a.fill(9)
        for j, b in enumerate(made):
            if j != i:
                np.testing.assert_array_equal(b, before[j])
    spans = sorted((address(a), address(a) + a.nbytes) for a in made if a.nbytes)
    assert all(hi <= lo for (_, hi), (lo, _) in zip(spans, spans[1:]))
    assert ar.nbytes == sum(a.nbytes for a in made)


def test_arrays_lie_side_by_side_in_one_buffer_until_it_is_full():
    ar = Arena(chunk=1024)
    a, b = ar.zeros(10), ar.zeros(3)  # 80 bytes, then 24 at the next multiple of ALIGN
    assert len(ar.buffers) == 1 and address(b) - address(a) == 80
    c = ar.zeros(200)  # 1600 bytes: more than a chunk, a buffer of its own
    d = ar.zeros(100)  # (no room left after c: a new chunk)
    assert len(ar.buffers) == 3 and ar.buffers[1].size == 1600 and ar.buffers[2].size == 1024
    assert all(ar.owns(x) for x in (a, b, c, d))
    assert not ar.owns(np.zeros(3)) and not Arena().owns(a)
    assert ar.owns(c[10:20]) and not ar.owns(np.concatenate([a, b]))


def test_a_chunk_too_small_for_the_alignment_is_refused():
    with pytest.raises(ConfigurationError, match="chunk"):
        Arena(chunk=8)
