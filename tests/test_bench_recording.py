"""The recording benchmarks run end to end at small sizes, and every file they write reads back."""

from __future__ import annotations

import pytest

from particleviz.bench import mcap_writers, recording


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_mcap_writers_all_produce_readable_files(compression, capsys):
    results = mcap_writers.run(points=2000, frames=12, chunk_size=1 << 16, repeat=1, compression=compression)
    expected = set(mcap_writers.WRITERS) - (set(mcap_writers.STREAMING) if compression != "none" else set())
    assert set(results) == expected and all(t > 0 for t in results.values())
    assert "chunks" in capsys.readouterr().out  # check_file read each one back with mcap's reader


def test_recording_bench_rows():
    result = recording.run(n=3000, steps=10, rounds=1)
    names = [r["config"] for r in result["rows"]]
    assert names[0] == "step alone (no sink)" and len(names) == 1 + len(recording.sinks())
    assert result["rows"][0]["overhead_ms"] == 0.0
    assert all(r["ms_per_step"] > 0 for r in result["rows"])
    # the CPU split: the simulation thread's extra and what the sink's own threads spent, per frame
    assert result["physics_ms_per_frame"] > 0
    for r in result["rows"]:
        assert r["other_threads_ms_per_frame"] >= 0 and abs(r["sim_thread_ms_per_frame"]) < 1e3
    worker = next(r for r in result["rows"] if r["config"].startswith("McapSink (default"))
    assert worker["other_threads_ms_per_frame"] > 0  # its writer thread encodes and writes the frames
    assert set(result["floors_ms"]) == {
        "frame pass (float32 positions + energies)",
        "os.write of one frame (12 B/particle)",
        "rerun encoder alone (ready float32 arrays)",
    }
    assert "| McapSink (default: stream writer, worker thread) |" in recording.markdown(result)


def test_recording_bench_reports_the_fraction_at_an_interval_and_with_a_busy_core():
    result = recording.run(n=3000, steps=20, rounds=1, every=5, busy=True)
    assert result["every"] == 5 and result["busy"]
    bare = result["rows"][0]
    assert bare["ratio"] == 1.0
    for r in result["rows"][1:]:  # the ratio is the paired run time over the sink-free one
        assert r["ratio"] > 0 and abs(r["ratio"] - (1 + r["overhead_steps"])) < 1e-9
    text = recording.markdown(result)
    assert "every 5th step" in text and "one core busy" in text and "run time vs no sink" in text
