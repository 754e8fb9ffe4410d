"""check_policy's one line in full and the ends of its ranges (the values predict refuses before
scoring anything; tests/pairs/test_selection.py has the refusals under the CLI's key names)."""

import pytest

from covis_lightning.errors import ConfigError
from covis_lightning.pairs import check_policy


@pytest.mark.parametrize(
    "policy, value, message",
    [
        ("topk_per_image", 0, "value must be an integer k >= 1 for policy='topk_per_image', got 0"),
        ("topk_per_image", float("inf"), "value must be an integer k >= 1 for policy='topk_per_image', got inf"),
        ("threshold", 1.2, "value must be a probability in [0, 1] for policy='threshold', got 1.2"),
        (
            "mst_budget",
            0.0,
            "value must be a fraction in (0, 1] (0.3 = 30% of the pairs) for policy='mst_budget', got 0.0",
        ),
        ("threshold", True, "value must be a probability in [0, 1] for policy='threshold', got True"),
        (
            "topk_percent",
            "0.3",
            "value must be a fraction in (0, 1] (0.3 = 30% of the pairs) for policy='topk_percent', got '0.3'",
        ),
        ("topk_per_image", None, "value must be an integer k >= 1 for policy='topk_per_image', got None"),
        ("best", 0.3, "policy must be one of threshold, topk_percent, topk_per_image, mst_budget, got 'best'"),
    ],
)
def test_check_policy_says_the_whole_rule_under_the_default_keys(policy, value, message):
    """The one line in full (default key names); a bool, a string or None is not a number, even
    one that float() would read."""
    with pytest.raises(ConfigError) as err:
        check_policy(policy, value)
    assert str(err.value) == message


@pytest.mark.parametrize("policy, value", [("topk_per_image", 1), ("threshold", 1.0), ("threshold", 0.0)])
def test_check_policy_accepts_the_ends_of_its_ranges(policy, value):
    check_policy(policy, value)
