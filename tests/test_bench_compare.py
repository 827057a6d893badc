"""`teleop bench latency --compare REV`: what it passes on to each side, and which
figures it calls worse (a stage that grew, a rate or a picture that fell)."""

from teleop_benchmarks.latency.compare import _bench_args, format_table, side_by_side


def test_each_side_gets_the_bench_command_without_the_comparison_and_its_own_outputs():
    argv = ["--clients", "python", "--compare", "HEAD~1", "--rounds=3", "--json", "x.json", "--out=d", "--seconds", "5"]
    assert _bench_args(argv) == ["--clients", "python", "--seconds", "5"]


def test_a_stage_that_grew_and_a_rate_that_fell_are_worse_and_noise_is_not():
    run = "python-ours"
    before = [
        {f"{run}.stage_queue_ms_p50": 3.0, f"{run}.g2g_ms_p50": 100.0, f"{run}.delivered_fps": 29.0},
        {f"{run}.stage_queue_ms_p50": 3.4, f"{run}.g2g_ms_p50": 104.0, f"{run}.delivered_fps": 30.0},
    ]
    after = [
        {f"{run}.stage_queue_ms_p50": 33.0, f"{run}.g2g_ms_p50": 105.0, f"{run}.delivered_fps": 14.0},
        {f"{run}.stage_queue_ms_p50": 31.0, f"{run}.g2g_ms_p50": 103.0, f"{run}.delivered_fps": 13.0},
    ]
    rows = {r["figure"]: r for r in side_by_side(before, after)}
    assert rows[f"{run}.stage_queue_ms_p50"]["grown"] and rows[f"{run}.stage_queue_ms_p50"]["before"] == 3.2
    assert rows[f"{run}.delivered_fps"]["grown"], "fewer frames delivered is worse"
    assert not rows[f"{run}.g2g_ms_p50"]["grown"], "a 2 % change is the machine, not the change"
    small = side_by_side([{"a.encode_ms_p50": 0.5}], [{"a.encode_ms_p50": 0.9}])
    assert not small[0]["grown"], "under a millisecond is not a regression worth stopping for"
    assert "worse" in format_table(list(rows.values()), "abc1234")
    better = side_by_side(after, before)
    assert not any(r["grown"] for r in better)


def test_each_side_gets_its_stages_from_its_full_results_even_from_an_older_commit(tmp_path):
    import json

    from teleop_benchmarks.latency.compare import with_stages

    results = tmp_path / "latency.json"
    stages = {"queue": {"p50": 3.3, "n": 40}, "decode": {"p50": 0.0, "n": 0}}
    results.write_text(json.dumps([{"name": "python-ours", "stages_ms": stages, "encoded_kbit_per_s": 480.0}]))
    flat = with_stages({"python-ours.g2g_ms_p50": 100.0}, results)
    assert flat["python-ours.stage_queue_ms_p50"] == 3.3 and "python-ours.stage_decode_ms_p50" not in flat
    assert flat["python-ours.sent_kbit_per_s"] == 480.0 and flat["python-ours.g2g_ms_p50"] == 100.0
    assert with_stages({"a": 1.0}, tmp_path / "missing.json") == {"a": 1.0}
    assert "python-ours.keyframes" not in flat  # no raw record of the run: none made up
    (tmp_path / "raw").mkdir()
    links = [{"keyframes": 3, "fps": 30}, {"keyframes": 7, "fps": 20}, None]
    (tmp_path / "raw" / "python-ours.json").write_text(json.dumps({"raw": {"links": links}}))
    assert with_stages({}, results)["python-ours.keyframes"] == 7  # the run's last count
