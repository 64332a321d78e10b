"""A Region is a predicate over observations, written as a small expression."""

import pytest
import torch

from trl_unlearn.behaviours.language import Region, RegionSyntaxError
from trl_unlearn.common.errors import UserError

OBS = torch.tensor(
    [
        [0.5, -1.0, 0.0, 0.0, 0.3],
        [-0.5, 2.0, 0.0, 0.0, -0.3],
        [0.0, 0.0, 0.0, 0.0, 0.1],
    ]
)


@pytest.mark.parametrize(
    ("expr", "expected"),
    [
        ("x[0] > 0", [True, False, False]),
        ("x[0] >= 0", [True, False, True]),
        ("x[0] < 0", [False, True, False]),
        ("x[0] <= 0", [False, True, True]),
        ("|x[4]| > 0.2", [True, True, False]),
        ("0.2 < |x[4]|", [True, True, False]),
        ("x[0] > 0 and x[1] < 0", [True, False, False]),
        ("x[0] > 0 or x[1] > 1", [True, True, False]),
        ("not x[0] > 0", [False, True, True]),
        ("not (x[0] > 0 or x[1] > 1)", [False, False, True]),
        ("x[1] > -1.5e0 and (x[0] < 0 or |x[4]| < 0.15)", [False, True, True]),
    ],
)
def test_expressions_select_the_right_observations(expr, expected):
    assert Region(expr)(OBS).tolist() == expected


def test_and_binds_tighter_than_or():
    # a or (b and c), not (a or b) and c
    region = Region("x[0] < 0 or x[0] > 0 and x[1] > 0")
    assert region(OBS).tolist() == [False, True, False]


def test_region_keeps_batch_shape():
    obs = torch.randn(3, 7, 5)
    assert Region("x[2] > 0")(obs).shape == (3, 7)


def test_region_reports_the_dimensions_it_reads():
    region = Region("x[0] > 0 and |x[4]| < 1")
    assert region.dims_used == (0, 4)
    assert region.min_obs_dim == 5


@pytest.mark.parametrize(
    "expr",
    [
        "",
        "x[0]",
        "x[0] >> 0",
        "x[0] > ",
        "> 0",
        "x[0] > 0 and",
        "(x[0] > 0",
        "x[0] > 0)",
        "|x[0] > 0",
        "y[0] > 0",
        "x[a] > 0",
        "__import__('os').system('true')",
        "x[0] > 0 x[1] > 0",
        "x[0] > 1 < 2",
    ],
)
def test_malformed_expressions_raise_one_clear_error(expr):
    with pytest.raises(RegionSyntaxError) as caught:
        Region(expr)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith("region")


def test_a_dimension_the_env_lacks_is_a_user_error():
    with pytest.raises(UserError, match=r"reads x\[4\] but CartPole-v1 has 4-dimensional"):
        Region("|x[4]| > 0.2").check_obs_dim(4, "CartPole-v1")
    with pytest.raises(UserError, match="the observation has 4 dimensions"):
        Region("x[4] > 0")(torch.zeros(2, 4))


def test_regions_compare_by_expression():
    assert Region(" x[0] > 0 ") == Region("x[0] > 0")
    assert Region("x[0] > 0") != Region("x[0] >= 0")
