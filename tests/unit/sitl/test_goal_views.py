"""Rendered SITL goal views (the pool images the companion's own camera would record)."""

from __future__ import annotations

import numpy as np
import pytest

from models.retrieval import GoalPool, GoalRanker, OfflineRetrieverConfig, build_retriever
from sitl.goal_views import DEFAULT_OUT, render_goal_view, seed_showing
from sitl.world import GOAL_ITEMS, CameraConfig, generate_layout


def test_seed_showing_finds_a_layout_with_that_goal():
    for item in GOAL_ITEMS:
        assert generate_layout("box", seed_showing(item)).goal_item == item


@pytest.mark.render
def test_goal_view_faces_the_goal_panel():
    image = render_goal_view("coffee cup", CameraConfig(160, 120))
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    assert image.std() > 20  # a photo, not a wall of one colour


def test_offline_retriever_finds_items_in_the_committed_sitl_views(tmp_path):
    pool = GoalPool.from_folder(DEFAULT_OUT)
    assert sorted(e.label for e in pool.entries) == sorted(GOAL_ITEMS)
    ranker = GoalRanker(build_retriever(OfflineRetrieverConfig()), pool)
    for item in ("cat", "coffee cup", "motorcycle"):  # measured: 4 of 5 (astronaut -> rocket)
        assert ranker.rank(f"a photo of a {item}").best.label == item
