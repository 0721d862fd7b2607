"""No memory growth per FMU instance: instantiate, initialise, 10 steps, terminate, free, many times in one
fresh process (harness.leak). The benchmark ``flexarm bench --fmu-leak`` runs 1000 cycles (measured
1.7 KiB per cycle for the plant over cycles 200-1000; 69 KiB before issue 12); this runs 150."""
import pytest

from harness.leak import measure

# Bound: the steady leak this guards against was 69 KiB per cycle. Over 120 measured cycles the slope of the
# resident set also carries allocator steps (a new 256 KiB pymalloc arena is ~2 KiB per cycle), so the bound
# is a few times the measured 1.7 KiB, far below the old leak.
MAX_GROWTH_PER_CYCLE = 8 * 1024


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_no_growth_per_instance(built_fmus, role):
    result = measure(built_fmus[role]["path"], n=150, warmup=30)
    assert result["cycles"] == 150
    assert result["growth_per_cycle_b"] < MAX_GROWTH_PER_CYCLE, result
