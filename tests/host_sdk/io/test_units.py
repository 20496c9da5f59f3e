"""Units: --units parsing and the BVH unit inferred from the skeleton's size."""

import copy

import numpy as np
import pytest

from host_sdk.io.bvh import read_bvh
from host_sdk.io.units import UNITS, UnitsError, infer_bvh_units, parse_units, rest_span


@pytest.fixture
def cmu(shared_data):
    return read_bvh(shared_data / "bvh" / "cmu_131_01_walk.bvh")


@pytest.mark.parametrize("text, metres", [("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254),
                                          ("MM", 0.001), (" cm ", 0.01), ("0.01", 0.01), ("2.5e-2", 0.025),
                                          ("cmu", 0.0254 / 0.45)])
def test_parse_units(text, metres):
    assert parse_units(text) == pytest.approx(metres, rel=1e-12)


@pytest.mark.parametrize("text", ["furlong", "", "0", "-1", "nan", "inf", "1e999"])
def test_parse_units_refuses_what_is_not_a_length(text):
    with pytest.raises(UnitsError, match="unit"):
        parse_units(text)


def test_cmu_rest_span_by_hand(cmu):
    # Lowest point: the lower toe's end site; highest: the head's. Both sums of the file's OFFSETs.
    names = cmu.names
    def chain(name):
        j, total = names.index(name), np.zeros(3)
        while j >= 0:
            total += cmu.joints[j].offset
            j = cmu.joints[j].parent
        return total
    top = chain("Head") + cmu.joints[names.index("Head")].end_site
    bottom = min((chain(t) + cmu.joints[names.index(t)].end_site)[1] for t in ("LeftToe", "RightToe"))
    assert rest_span(cmu) == pytest.approx(top[1] - bottom, rel=1e-9)


def test_cmu_walk_is_inferred_as_cmu_units(cmu):
    scale, msg = infer_bvh_units(cmu)
    assert scale == pytest.approx(0.0254 / 0.45)
    # hw_mocks' scene, built independently from the ASF's ':units length 0.45', puts the hips 0.95 m up.
    assert cmu.frames[0, 1] * scale == pytest.approx(0.954, abs=0.01)
    assert "cmu" in msg and "--units" in msg and "1.37 m" in msg


@pytest.mark.parametrize("unit", ["m", "cm", "mm", "in"])
def test_the_same_skeleton_in_other_units_is_recognised(cmu, unit):
    scaled = copy.deepcopy(cmu)
    factor = UNITS["cmu"] / UNITS[unit]
    for j in scaled.joints:
        j.offset = j.offset * factor
        if j.end_site is not None:
            j.end_site = j.end_site * factor
    scale, msg = infer_bvh_units(scaled)
    assert scale == UNITS[unit]
    assert f"inferred as {unit} " in msg


def test_a_skeleton_no_unit_makes_adult_says_so(cmu):
    tiny = copy.deepcopy(cmu)
    for j in tiny.joints:       # 0.3 m in metres, 30 m in inches... no unit gives 1.2-2 m
        j.offset = j.offset * 0.3 / 24.27
        if j.end_site is not None:
            j.end_site = j.end_site * 0.3 / 24.27
    scale, msg = infer_bvh_units(tiny)
    assert "uncertain" in msg and "--units" in msg
    assert scale in UNITS.values()


def test_a_flat_skeleton_is_refused(cmu):
    flat = copy.deepcopy(cmu)
    for j in flat.joints:
        j.offset = np.zeros(3)
        j.end_site = None
    with pytest.raises(UnitsError, match="no extent"):
        infer_bvh_units(flat)
