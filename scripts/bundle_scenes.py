"""Write `service/static/scenes.json`: a few ETH-UCY test scenes for the web page's trajectory view.

Each scene is one Social-GAN window (20 consecutive frames, every agent present in all of them)
of a fold's test file: 8 observed steps per agent, and the 12 that followed as the ground truth.
Picks, per file, the window with the most agents (at most `--agents`), so the picture has company.
Usage: python scripts/bundle_scenes.py [--data ../shared/data/eth_ucy/all_data]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES = {
    "ETH (biwi_eth)": "biwi_eth",
    "HOTEL (biwi_hotel)": "biwi_hotel",
    "ZARA1 (crowds_zara01)": "crowds_zara01",
}
OBSERVED, FUTURE = 8, 12


def windows(rows: list[tuple[float, float, float, float]], most: int) -> dict:
    tracks: dict[float, dict[float, tuple[float, float]]] = defaultdict(dict)
    for frame, agent, x, y in rows:
        tracks[agent][frame] = (x, y)
    frames = sorted({row[0] for row in rows})
    best: dict = {}
    for start in range(0, len(frames) - OBSERVED - FUTURE + 1):
        span = frames[start : start + OBSERVED + FUTURE]
        present = [agent for agent, track in tracks.items() if all(frame in track for frame in span)]
        if 3 <= len(present) <= most and len(present) > len(best.get("agents", [])):
            best = {
                "agents": [
                    {"id": str(int(agent)), "positions": [list(tracks[agent][f]) for f in span[:OBSERVED]]}
                    for agent in present
                ],
                "future": [[list(tracks[agent][f]) for f in span[OBSERVED:]] for agent in present],
                "first_frame": int(span[0]),
            }
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared/data/eth_ucy/all_data")
    parser.add_argument("--agents", type=int, default=8)
    args = parser.parse_args()
    scenes = []
    for name, stem in FILES.items():
        text = (args.data / f"{stem}.txt").read_text().split("\n")
        rows = [tuple(float(v) for v in line.split()) for line in text if line.strip()]
        window = windows(rows, args.agents)  # type: ignore[arg-type]
        scenes.append({"name": f"{name}, frame {window.pop('first_frame')}", "unit": "m", **window})
    out = ROOT / "service/static/scenes.json"
    out.write_text(json.dumps(scenes, separators=(",", ":")) + "\n")
    print(f"wrote {out} ({out.stat().st_size} bytes, {[len(s['agents']) for s in scenes]} agents)")


if __name__ == "__main__":
    main()
