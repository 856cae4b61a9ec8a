"""Unit tests of fivebar_testing.benchkit's figures (no ROS)."""

import math

from fivebar_testing import benchkit as kit
import numpy as np


def test_stamp_figures_counts_missing_periods_and_keeps_them_out_of_the_jitter():
    period = 0.001
    t = np.arange(1000) * period
    t[500] += 20e-6  # one late stamp: two periods off by 20 µs
    t = np.delete(t, [100, 101])  # two lost messages
    s = kit.stamp_figures(t, period)
    assert s['received'] == 998
    assert s['missing'] == 2
    assert math.isclose(s['max_gap_ms'], 3.0, rel_tol=1e-6)
    assert math.isclose(s['jitmax'], 20.0, rel_tol=1e-3)
    assert s['jit50'] < 1e-3
    assert math.isclose(s['rate'], 1000.0, rel_tol=1e-6)  # periods seen, losses included
    assert s['recv_rate'] < 999.0  # messages received


def test_diag_log_uses_only_readings_whose_statistics_lie_inside_the_run():
    log = kit.DiagLog()
    start = 1000.0
    log._t_start = start
    log._start = 0
    # a reading at start + 5 s covering 10 s (includes warm-up), then clean ones
    log.add(start + 5.0, {'stats_window_samples': '10000', 'rate_hz_target': '1000',
                          'period_jitter_p99_us': '900', 'cycles': '5000'})
    log.add(start + 10.5, {'stats_window_samples': '10000', 'rate_hz_target': '1000',
                           'period_jitter_p99_us': '3', 'cycles': '10500'})
    log.add(start + 11.5, {'stats_window_samples': '10000', 'rate_hz_target': '1000',
                           'period_jitter_p99_us': '5', 'cycles': '11500'})
    log._end = len(log.entries)
    assert log.worst('period_jitter_p99_us') == 5.0
    assert log.median('period_jitter_p99_us') == 4.0
    assert not log.partial
    assert math.isclose(log.rate('cycles'), 1000.0)
    assert log.delta('cycles') == 6500.0


def test_diag_log_flags_a_run_shorter_than_the_statistics_window():
    log = kit.DiagLog()
    log._t_start, log._start = 1000.0, 0
    log.add(1003.0, {'stats_window_samples': '10000', 'rate_hz_target': '1000',
                     'period_jitter_p99_us': '7'})
    log._end = 1
    assert log.worst('period_jitter_p99_us') == 7.0
    assert log.partial


def test_hogs_are_stopped_when_the_block_ends():
    with kit.hogs('hogs') as procs:
        assert len(procs) == 2
        assert all(p.poll() is None for p in procs)
    assert all(p.poll() is not None for p in procs)
    with kit.hogs('quiet') as procs:
        assert procs == []


def test_floor_runs_no_more_cycles_than_deadlines():
    out = kit.run_floor(200.0, 'sleep_spin', 200.0, 0, -1, duration=0.5, warmup=0.1)
    assert 0 < out['cycles'] <= 0.5 * 200 + 1, out  # one cycle per deadline at most
    assert out['rate'] > 0.0, out
    assert out['overruns'] >= 0 and out['late'] >= 0
    assert out['scheduling'].startswith('SCHED_OTHER'), out
    assert 0.0 <= out['cpu'] <= 100.0 * 1.5, out


def test_markdown_table_aligns_columns():
    text = kit.markdown_table(['a', 'bb'], [['1', '22222'], ['333', '4']])
    lines = text.splitlines()
    assert len({len(line) for line in lines}) == 1
    assert lines[1].startswith('|---')
    assert kit.fmt(float('nan')) == 'n/a' and kit.fmt(1.25, '.1f') == '1.2'
