import numpy as np
import pytest
import torch

from agpose import geometry
from agpose.geometry import box_corners, canonicalize_symmetric, symmetric_ids
from agpose.models.rotation import rotation_about_x, rotation_about_y

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)


def test_box_corners_reference_order():
    c = box_corners(np.array([2.0, 4.0, 6.0]))
    expected = [
        [1, 2, 3], [1, 2, -3], [-1, 2, 3], [-1, 2, -3],
        [1, -2, 3], [1, -2, -3], [-1, -2, 3], [-1, -2, -3],
    ]  # fmt: skip
    np.testing.assert_array_equal(c, expected)
    assert c.dtype == np.float64
    assert box_corners(np.ones((5, 3), np.float32)).shape == (5, 8, 3)
    assert box_corners(np.ones((5, 3), np.float32)).dtype == np.float32


def test_ids_one_convention_and_its_nocs_view():
    assert geometry.CATEGORIES[geometry.MUG_ID] == "mug"
    assert [geometry.CATEGORIES[i] for i in geometry.SYMMETRIC_IDS] == ["bottle", "bowl", "can"]
    assert (
        tuple(geometry.nocs_id(c) for c in geometry.SYMMETRIC_IDS) == (1, 2, 4)
        and geometry.nocs_id(geometry.MUG_ID) == 6
    )
    assert symmetric_ids(True) == (0, 1, 3) and symmetric_ids(False) == (0, 1, 3, 5)


def test_canonicalize_symmetric_only_symmetric_categories():
    f64 = lambda a: torch.tensor([a], dtype=torch.float64)
    R = rotation_about_x(f64(0.4)) @ rotation_about_y(f64(1.1))
    canon = lambda cat, handle=True: canonicalize_symmetric(R, torch.tensor([cat]), symmetric_ids(handle))
    Rc = canon(0)  # bottle
    torch.testing.assert_close(Rc[:, :, 1], R[:, :, 1], atol=1e-12, rtol=0)
    torch.testing.assert_close(Rc, rotation_about_x(f64(0.4)), atol=1e-12, rtol=0)
    assert torch.equal(canon(2), R)  # camera
    assert torch.equal(canon(5, handle=True), R)  # mug, handle visible
    torch.testing.assert_close(canon(5, handle=False), Rc, atol=1e-12, rtol=0)
