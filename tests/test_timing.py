"""matedit.core.timing: kernel counters nest, and each leaves the stack by identity."""
import time
import drjit as dr
import mitsuba as mi

from matedit.core.timing import _ACTIVE, KernelCounter, StageTimer


def test01_nested_counters_with_equal_lists():
    # Two counters whose entry lists are equal (both empty) used to remove each other's list by value.
    with KernelCounter() as outer:
        with KernelCounter() as a:
            pass
        with KernelCounter() as b:
            x = dr.arange(mi.Float, 1000) * 2.0
            dr.eval(x)
            with KernelCounter():
                pass
        assert outer.entries is not a.entries
    assert _ACTIVE == []
    assert b.launched >= 1 and outer.launched >= b.launched


def test02_stage_timer_nests():
    t = StageTimer()
    with t("outer"):
        with t("inner"):
            dr.eval(dr.arange(mi.Float, 10) + 1.0)
        with t("inner2"):
            pass
    s = t.summary()
    assert set(s) == {"outer", "inner", "inner2"} and s["outer"]["last_s"] >= s["inner"]["last_s"]
    assert _ACTIVE == []


def test_stage_timer_listeners_see_each_stage_start_and_end():
    """The cold-start progress hook: a listener hears every stage's start, then its end with the wall time
    the timer records (what the studio's progress bar shows)."""
    timer = StageTimer()
    events = []
    timer.listeners.append(lambda *e: events.append(e))
    for stage in ("a", "b"):
        with timer(stage):
            time.sleep(0.01)
    assert [(s, e) for s, e, _ in events] == [("a", "start"), ("a", "end"), ("b", "start"), ("b", "end")]
    assert events[1][2] == timer.records["a"]["last_s"] and events[1][2] >= 0.01     # measured ~0.010
