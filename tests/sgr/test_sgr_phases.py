"""Phase timing (sgr.utils.phases): nested phases exclude their children, and nothing records without a recorder."""

import time

from sgr.utils.phases import breakdown, merged, phase, recording


def test_nested_phases_add_up_to_the_recorded_span():
    with phase("nobody records this"):
        pass
    t0 = time.perf_counter()
    with recording() as rec:
        with phase("training"):
            time.sleep(0.02)
            with phase("point cache"):
                time.sleep(0.03)
        with phase("training"):  # a second block of the same name adds to it
            time.sleep(0.01)
    span = time.perf_counter() - t0
    assert list(rec.seconds) == ["point cache", "training"]
    assert 0.03 <= rec.seconds["point cache"] < 0.2
    assert 0.03 <= rec.seconds["training"] < 0.2  # 0.02 + 0.01, without the cache's 0.03
    assert sum(rec.seconds.values()) <= span


def test_merged_and_breakdown():
    assert merged({"a": 1.04, "b": 2.0}, None, {"a": 1.0, "junk": "x"}) == {"a": 2.0, "b": 2.0}
    lines = breakdown({"training": 75.0, "demos": 5.0}, 100.0)
    assert [ln.split()[0] for ln in lines] == ["training", "other", "demos"]
    assert lines[0].rstrip().endswith("75.0%") and "20.0%" in lines[1]
