#!/usr/bin/env python3
"""Writes the vision-language fixture of crates/data/tests: a LLaVA-style conversation file and
its JPEG images (Pillow), one RGB and one greyscale. Run by hand: python3 tools/data/make_vl_fixture.py"""

import json
import pathlib

from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parents[2] / "crates/data/tests/fixtures/vl"
ROOT.mkdir(parents=True, exist_ok=True)
Image.new("RGB", (24, 16), (200, 30, 40)).save(ROOT / "red.jpg", quality=95)
Image.new("L", (8, 8), 90).save(ROOT / "grey.jpg", quality=95)
records = [
    {"id": "a", "image": "red.jpg", "conversations": [
        {"from": "human", "value": "<image>\nWhat colour is the block?"},
        {"from": "gpt", "value": "Red."}]},
    {"id": "b", "image": ["red.jpg", "grey.jpg"], "conversations": [
        {"from": "human", "value": "<image><image>\nWhich is brighter?"},
        {"from": "gpt", "value": "The first."},
        {"from": "human", "value": "Sure?"},
        {"from": "gpt", "value": "Yes."}]},
]
(ROOT / "conversations.json").write_text(json.dumps(records, indent=1))
print("wrote", ROOT)
