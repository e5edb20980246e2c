"""bench.uds_fuzz_bench on a few thousand requests: the same invariants as the full run
(`python -m bench.uds_fuzz_bench`, 100,000 requests; docs/uds-fuzz-bench.md)."""

from __future__ import annotations

from bench import uds_fuzz_bench


def test_a_short_fuzz_run_keeps_every_invariant() -> None:
    tally, elapsed, samples = uds_fuzz_bench.run(3000, seed=7)
    assert tally.requests >= 3000 and elapsed > 0
    assert tally.malformed == [] and tally.unexpected_silence == []
    assert tally.routines_without_access == []
    assert tally.nrcs[0x36] > 0 and tally.nrcs[0x37] > 0  # brute force locked out
    assert tally.obd_failures == 0 and tally.obd_probes > 0
    assert samples >= 0.9 * elapsed / 0.5 - 2
