"""No memory growth per FMU instance: instantiate, initialise, 10 steps, terminate, free, many times in one
fresh process (harness.leak), with a garbage collection after each cycle so that the host's own cyclic
garbage does not blur the slope. The benchmark ``flexarm bench --fmu-leak`` runs 1000 cycles (69 KiB per
cycle before issue 12); this runs 100 and measures the last 60."""
import pytest

from harness.leak import measure

pytestmark = pytest.mark.fmu

# The steady leak this guards against was 69 KiB per cycle; measured here 0.5 (plant) and 0.9 KiB (controller)
# per cycle. Over 60 cycles one more 256 KiB pymalloc arena alone is 4.3 KiB per cycle: the bound allows that.
MAX_GROWTH_PER_CYCLE = 8 * 1024


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_no_growth_per_instance(built_fmus, role):
    result = measure(built_fmus[role]["path"], n=100, warmup=40, collect=True)
    assert result["cycles"] == 100 and result["collect"]
    assert result["growth_per_cycle_b"] < MAX_GROWTH_PER_CYCLE, result
