"""The whole flow over HTTP for the MuJoCo painting task: simulate -> discover -> rollout (success >= 0.95)."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_painting_from_simulator_to_successful_rollout(client):
    tasks = {t["name"]: t for t in client.simulators()["items"]}
    painting = tasks["painting"]
    assert painting["attributes"] == [{"name": "brush", "dim": 3}]
    assert painting["action_space"] == {"kind": "discrete", "n": 6, "dim": None} and painting["layouts"]

    simulate = client.simulate("painting", episodes=200, layout=0, seed=0, idempotency_key="paint-data")
    assert simulate["kind"] == "simulate"
    done = client.wait_job(simulate["id"], timeout=600)
    assert done["state"] == "succeeded", done
    dataset = client.get_dataset(done["result"]["dataset_id"])
    assert dataset["source"] == "simulator" and dataset["n_episodes"] == 200
    assert dataset["attributes"] == painting["attributes"]

    discover = client.wait_job(client.submit_job(dataset["id"], {"seed": 0})["id"], timeout=1200)
    assert discover["state"] == "succeeded", discover
    model_id = discover["result"]["model_id"]
    units = client.get_graph(model_id)["memory_units"]
    assert [u["attribute"] for u in units] == ["brush"] and units[0]["target"] == "reward"

    rollout = client.rollout(model_id, "painting", episodes=20, layout=0, seed=1, render=True)
    assert rollout["kind"] == "rollout" and rollout["model_id"] == model_id
    finished = client.wait_job(rollout["id"], timeout=900)
    assert finished["state"] == "succeeded", finished
    result = finished["result"]["rollout"]
    assert result["n_episodes"] == 20 and len(result["episodes"]) == 20
    assert result["success_rate"] >= 0.95, result["success_rate"]
    first = result["episodes"][0]
    assert set(first) == {"return", "success", "length", "hidden"} and len(first["hidden"]) == first["length"] + 1
    assert finished["result"]["video"] is True
    gif = client.get_video(rollout["id"])
    assert gif[:6] in (b"GIF87a", b"GIF89a") and len(gif) > 10_000
