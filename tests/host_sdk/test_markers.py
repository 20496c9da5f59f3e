import numpy as np
import pytest

from host_sdk.markers import Markers3D, MarkersError


def test_defaults_and_slicing():
    xyz = np.arange(4 * 2 * 3, dtype=float).reshape(4, 2, 3)
    xyz[1, 0] = np.nan
    m = Markers3D(["A", "B"], xyz, 100.0, first_frame=10)
    assert m.residual.shape == (4, 2) and np.isnan(m.residual).all()
    assert m.cameras.dtype == np.uint64 and not m.filled.any()
    assert m.visible()[1].tolist() == [False, True]
    sub = m.frames(1, 3).select(["B"])
    assert sub.first_frame == 11 and sub.labels == ["B"]
    np.testing.assert_array_equal(sub.xyz[:, 0], xyz[1:3, 1])


@pytest.mark.parametrize("kwargs, word", [
    (dict(labels=["A"], xyz=np.zeros((3, 2, 3)), rate_hz=1.0), "labels for 2"),
    (dict(labels=["A", "A"], xyz=np.zeros((3, 2, 3)), rate_hz=1.0), "unique"),
    (dict(labels=["A"], xyz=np.zeros((3, 1, 2)), rate_hz=1.0), "(F, M, 3)"),
    (dict(labels=["A"], xyz=np.zeros((3, 1, 3)), rate_hz=0.0), "rate_hz"),
    (dict(labels=["A"], xyz=np.zeros((3, 1, 3)), rate_hz=1.0, filled=np.zeros((2, 1))), "filled"),
])
def test_inconsistent_arrays_are_refused(kwargs, word):
    with pytest.raises(MarkersError, match=word.replace("(", r"\(").replace(")", r"\)")):
        Markers3D(**kwargs)


def test_unknown_label_names_the_labels():
    m = Markers3D(["LASI", "RASI"], np.zeros((1, 2, 3)), 120.0)
    with pytest.raises(MarkersError, match="LASI, RASI"):
        m.index("LHEE")
