"""The in-process rig's runs make the garbage collector's passes rare, and leave it as found."""

from __future__ import annotations

import gc

from deploy.rig.inprocess import YOUNG_THRESHOLD, rare_collections


def test_a_run_freezes_and_raises_the_threshold_then_restores_both() -> None:
    before = gc.get_threshold(), gc.get_freeze_count()
    with rare_collections():
        inside = gc.get_threshold()[0], gc.get_freeze_count()
    assert inside[0] == max(before[0][0], YOUNG_THRESHOLD) and inside[1] > 0
    assert (gc.get_threshold(), gc.get_freeze_count()) == before


def test_a_freeze_made_outside_is_left_to_its_owner() -> None:
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        with rare_collections():
            pass
        assert gc.get_freeze_count() == frozen > 0
    finally:
        gc.unfreeze()
