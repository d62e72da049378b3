"""The shield's table (issue #29): the study's protocol with every contender with and without the safety
shield, on fresh test seeds (``auv-env study shield``).

The contenders: the reference, the shipped ``residual_robust`` and plain PPO (``plain_field``), each bare
and as ``shielded:SPEC``, and ``residual_shielded``, trained with the shield in its env's step (and on
``auv_formation_v2``'s reward, with its progress term), flown shielded as it was trained
(``training/configs/study/residual_shielded.toml``); the targets are judged for it. The test seeds are
:data:`SHIELD_TEST_SEEDS` (7300-7319: not the study's 7100-7119, which chose nothing but made the
table that asked for the shield, nor the claims' 7200-7219), on the study's scenarios and held-out
layouts; the statistics and targets are the study's.
"""

from __future__ import annotations

from training.study import MODELS, ContenderSet

__all__ = ["SHIELD_CONTENDERS", "SHIELD_LEARNED", "SHIELD_TEST_SEEDS"]

SHIELD_TEST_SEEDS = tuple(range(7300, 7320))

SHIELD_CONTENDERS = (
    ContenderSet("reference", "reference", label="the paper's controller"),
    ContenderSet("shielded_reference", "shielded:reference", label="the reference, shielded"),
    ContenderSet("residual_robust", "residual", MODELS / "residual_robust", "the shipped robust residual"),
    ContenderSet(
        "shielded_residual_robust", "shielded:residual", MODELS / "residual_robust", "that residual, shielded"
    ),
    ContenderSet("plain_field", "ppo", MODELS / "plain_field", "plain PPO (no base policy)"),
    ContenderSet("shielded_plain_field", "shielded:ppo", MODELS / "plain_field", "plain PPO, shielded"),
    ContenderSet(
        "residual_shielded",
        "shielded:residual",
        MODELS / "residual_shielded",
        "the residual trained with the shield in the loop (v2 reward), shielded",
    ),
)
#: The contender the targets are judged for.
SHIELD_LEARNED = "residual_shielded"
