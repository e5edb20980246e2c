"""bench.uds_fuzz_bench on a few thousand requests: the same invariants as the full run
(`python -m bench.uds_fuzz_bench`, 100,000 requests; docs/uds-fuzz-bench.md). The security
ones hold exactly; those that depend on timing (an answer within the tester's 250 ms, the
samples diagnosed meanwhile) get a margin for a loaded CI machine."""

from __future__ import annotations

from bench import uds_fuzz_bench


def test_a_short_fuzz_run_keeps_every_invariant() -> None:
    tally, elapsed, samples = uds_fuzz_bench.run(3000, seed=7)
    assert tally.requests >= 3000 and elapsed > 0
    assert tally.malformed == []
    assert tally.routines_without_access == []
    assert tally.nrcs[0x36] > 0 and tally.nrcs[0x37] > 0  # brute force locked out
    assert tally.obd_probes > 0 and tally.obd_failures <= 2
    assert len(tally.unexpected_silence) <= 3, tally.unexpected_silence
    assert samples >= 0.5 * elapsed / 0.5 - 2
