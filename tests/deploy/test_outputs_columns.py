"""The recorder's column packing: its fast paths give what the general path gives."""

from __future__ import annotations

from typing import Any

import numpy as np

from bus.messages import Diagnosis
from deploy.outputs import files as outputs
from deploy.outputs.summary import summary_decel_margin


def _general(msgs: list[Any]) -> dict[str, np.ndarray]:
    """The same messages through the general path only (as mappings, not dataclasses)."""
    rows = [{"k": m.k, "t": m.t, "src": m.src, "t_wall": m.t_wall, "v": m.v, "r_cc": m.r_cc,
             "r_a": m.r_a, "state": m.state, "extra": m.extra} for m in msgs]
    return outputs._columns(rows)


def test_fast_paths_match_the_general_path_on_uniform_and_mixed_fields() -> None:
    msgs = []
    for k in range(12):
        extra: dict[str, Any] = {
            "flag": k % 2 == 0,                        # one exact type: bool
            "mixed": k if k % 3 else 0.5,              # int and float: float column
            "maybe": None if k < 4 else float(k),      # None then float: NaN first
            "lane": {"A": "", "B": "stopped"} if k % 4 else {"A": "x"},  # keys vary
            "chans": (1, 2) if k % 5 else (1,),        # tuple lengths vary
            "gone": [k],                               # lists are left out
        }
        msgs.append(Diagnosis(k=k, t=k / 100, src="supervisor",
                              r_cc={"ngg": 0.1 * k, "npt": 1.0},
                              r_a={"ngg": (0.1, 0.2 * k)}, state={"ngg": ("ok", "soft")},
                              extra=extra))
    fast, general = outputs._columns(msgs), _general(msgs)
    assert fast.keys() == general.keys()
    assert "extra.gone" not in fast and fast["extra.flag"].dtype == bool
    assert fast["extra.chans.1"].dtype.kind == "f" and np.isnan(fast["extra.chans.1"][5])
    for name in fast:
        assert fast[name].dtype == general[name].dtype, name
        np.testing.assert_array_equal(fast[name], general[name])


def test_per_signal_structs_with_entries_unset_in_some_messages() -> None:
    # texh is set from frame 3 on, ngg (earlier in field order) from frame 5: the general path
    # orders the columns by first appearance, and leaves NaN where an entry is unset
    msgs = [Diagnosis(k=k, t=k / 100, src="supervisor",
                      r_cc={**({"ngg": 0.5 * k} if k >= 5 else {}),
                            **({"texh": 1.0 + k} if k >= 3 else {}), "wf": 2.0},
                      r_a={"p3": (0.1, 0.2)} if k % 2 else {},
                      state={"ngg": ("ok", "hard" if k > 6 else "ok")})
            for k in range(9)]
    fast, general = outputs._columns(msgs), _general(msgs)
    assert fast.keys() == general.keys()
    for field in ("r_cc.", "r_a.", "state."):  # each field's columns in the same order
        assert [n for n in fast if n.startswith(field)] == [
            n for n in general if n.startswith(field)]
    assert [n for n in fast if n.startswith("r_cc.")] == ["r_cc.wf", "r_cc.texh", "r_cc.ngg"]
    assert np.isnan(fast["r_cc.ngg"][:5]).all() and fast["r_cc.ngg"][5] == 2.5
    for name in fast:
        assert fast[name].dtype == general[name].dtype, name
        np.testing.assert_array_equal(fast[name], general[name])


def test_the_decel_margin_of_a_recording_with_a_gap_compares_the_same_frames() -> None:
    """A loaded host can leave a recording one key's message short (the plant's truth of a
    frame lost, its actuator message kept): the summary compares frame with frame instead
    of failing on two series of different lengths."""
    k = np.arange(10)
    truth = {"k": k, "t": k * 0.01, "values.ngg": np.full(10, 11000.0),
             "values.t0": np.full(10, 288.15), "values.p3": np.full(10, 1.7e6)}
    wf = np.full(10, 0.9)
    wf[7] = 0.5  # the smallest margin, at frame 7
    act = {"k": k, "t": k * 0.01, "wf_demand": wf}
    whole = summary_decel_margin(outputs.RunData({"plant/truth": truth,
                                                          "plant/actuator": act}, []))
    gap = {c: np.delete(v, 4) for c, v in truth.items()}  # frame 4's truth lost
    short = summary_decel_margin(outputs.RunData({"plant/truth": gap,
                                                          "plant/actuator": act}, []))
    assert short == whole and whole["decel_margin_min_t_s"] == 0.07
