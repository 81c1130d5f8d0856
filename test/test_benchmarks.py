"""``ltmap bench`` writes every figure the issue asks for, and the synthetic routes behave."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import time

import numpy as np
import pytest

from ltmap_ros.benchmarks import (_fastest, CommandLatency, CorridorConfig, CorridorWorld,
                                  FrameCosts)
from ltmap_ros.cli import bench as bench_cli
from ltmap_ros.core.tree import TreeConfig


def test_bench_json_holds_frame_ratios_scaling_and_memory(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    bench_cli.add_arguments(parser)
    out = tmp_path / 'bench.json'
    args = parser.parse_args(['--frames', '4', '--repeats', '1', '--length-m', '6',
                              '--frame-route-m', '6', '--frame-spacing-m', '1.0',
                              '--scaling-viewframes', '300', '--localise-trials', '3',
                              '--json', str(out)])
    assert bench_cli.run(args) == 0
    report = json.loads(out.read_text())
    frames = report['frame_ratios']
    for key in ('teach_frame', 'repeat_frame', 'repeat_frame_p95'):
        assert math.isfinite(frames[key]) and frames[key] > 0.0
    assert frames['repeat_frame_p95'] >= frames['repeat_frame']
    assert frames['ms']['repeat_frame_max'] >= frames['ms']['repeat_frame_p95']
    # the same figures in CPU time, from the same passes
    cpu = report['frame_ratios_cpu']
    for key in ('teach_frame', 'repeat_frame', 'repeat_frame_p95'):
        assert math.isfinite(cpu[key]) and cpu[key] > 0.0
    assert cpu['repeat_frame_p95'] >= cpu['repeat_frame']
    assert cpu['ms']['repeat_frame_max'] >= cpu['ms']['repeat_frame_p95']
    assert cpu['ms']['bare_orb_repeat'] > 0.0 and cpu['map'] == frames['map']
    assert set(report['ratios_cpu']) == set(report['ratios'])
    assert report['ratios_cpu']['bare_orb'] == 1.0 and report['seconds_cpu']['extract'] > 0.0
    scaling = report['scaling']
    assert scaling['insert_ratio_10000_vs_100'] > 0.0
    assert scaling['localise_speedup_10000'] > 1.0
    assert 0.0 <= scaling['localise_top1_agreement'] <= 1.0
    assert scaling['synthetic_map']['viewframes'] == 300
    assert 0.0 < scaling['map_load_s_1km'] < 60.0
    assert scaling['km_map']['viewframes'] == round(1000.0 / 0.7)
    memory = report['memory']
    # 36 bytes per entry in the file's arrays (format 2), plus nodes, viewframes, the header
    # and the zip container
    assert 36.0 <= memory['bytes_per_entry_disk'] < 42.0
    assert memory['bytes_per_entry_memory'] > 0.0
    assert memory['repeat_controller_rss_bytes'] > memory['map_resident_bytes'] > 0


def test_frame_costs_keep_the_fastest_pass_per_frame() -> None:
    costs = _fastest([FrameCosts([1.0, 2.0], [3.0, 9.0]),
                      FrameCosts([2.0, 1.0], [4.0, 5.0])])
    assert costs.orb == [1.0, 1.0] and costs.frame == [3.0, 5.0]
    summary = costs.summary()
    assert summary['ratio'] == 4.0 and summary['max_ms'] == 5000.0


def test_frame_costs_time_both_clocks_and_summarise_either() -> None:
    costs = FrameCosts()
    spin_until = time.process_time() + 0.02

    def spin() -> None:
        while time.process_time() < spin_until:
            pass

    costs.time(spin, lambda: time.sleep(0.05))
    assert costs.orb_cpu[0] >= 0.015 and costs.orb[0] >= costs.orb_cpu[0] - 0.005
    assert costs.frame[0] >= 0.05 and costs.frame_cpu[0] < 0.5 * costs.frame[0]
    costs = _fastest([FrameCosts([1.0, 1.0], [9.0, 9.0], [0.5, 0.5], [1.0, 4.0]),
                      FrameCosts([1.0, 1.0], [9.0, 9.0], [0.5, 0.25], [2.0, 3.0])])
    assert costs.orb_cpu == [0.5, 0.25] and costs.frame_cpu == [1.0, 3.0]
    cpu, wall = costs.summary('cpu'), costs.summary('wall')
    assert cpu['ratio'] == 2.0 / 0.375 and cpu['max_ms'] == 3000.0
    assert wall['ratio'] == 9.0
    with pytest.raises(ValueError):
        costs.summary('thread')


def test_command_latency_matches_commands_to_images_by_stamp() -> None:
    tally = CommandLatency()
    ms = 1_000_000
    for i in range(10):
        tally.image(1000 * ms + 100 * ms * i)
    # images 0-7 answered (image 3 twice: the first counts), 8 and 9 not; a timer command
    # with a stamp of no image answers nothing
    for i in range(8):
        tally.command(1000 * ms + 100 * ms * i, 1000 * ms + 100 * ms * i + (i + 1) * ms)
    tally.command(1300 * ms, 1300 * ms + 90 * ms)
    tally.command(1250 * ms, 1251 * ms)
    assert tally.answered(1300 * ms) and not tally.answered(1250 * ms + 1)
    figures = tally.figures(1000 * ms, 1900 * ms)
    assert (figures['images'], figures['answered']) == (10, 8)
    assert figures['answered_fraction'] == 0.8
    assert figures['p50_ms'] == 4.5 and figures['max_ms'] == 8.0
    assert figures['p99_ms'] == pytest.approx(7.93)
    window = tally.figures(1100 * ms, 1400 * ms)      # images 1-4
    assert (window['images'], window['answered'], window['max_ms']) == (4, 4, 5.0)
    empty = tally.figures(5000 * ms, 6000 * ms)
    assert empty['images'] == 0 and math.isnan(empty['p99_ms'])


def test_corridor_views_see_near_and_far_landmarks_and_share_far_ones() -> None:
    world = CorridorWorld(200, CorridorConfig(dropout=0.0, flipped_bits=0), seed=1)
    rng = np.random.default_rng(0)
    first, second = world.view(50.0, rng), world.view(50.7, rng)
    assert 150 < len(first) < 400
    np.testing.assert_allclose(np.linalg.norm(first.bearings, axis=1), 1.0, atol=1e-12)
    tree = world.taught(TreeConfig(max_hamming=50, max_angle=math.radians(2.0)))
    assert len(tree) == 200
    # Far landmarks stay within the tree's gate between viewframes: shared, stored once.
    assert tree.stats().entries < 0.95 * sum(len(view) for view in tree.viewframes())
    assert len(second) > 0
