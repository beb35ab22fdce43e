"""The README's "Topics and payloads" section held to the payload Structs (``msgspec.json.schema``)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import msgspec
import pytest

from pft.recording import Demo
from services import schema
from services.schema.base import schema_hook

README = Path(__file__).resolve().parents[1] / "README.md"
SECTIONS = {
    "state": (schema.StateMessage,), "status": (schema.StatusMessage,), "episode": (schema.EpisodeMessage,),
    "likelihoods": (schema.LikelihoodsMessage,), "tubes": (schema.TubesMessage,), "task": (schema.TaskMessage,),
    "demos": (schema.DemosMessage, Demo), "ack": (schema.Reply, schema.ErrorReply), "changed": (schema.ChangeNotice,),
    "learn": (schema.LearnRequest, schema.LearnReply, schema.ProgressMessage),
    "learn plan": (schema.LearnPlanRequest, schema.LearnPlanReply), "plan": (schema.PlanMessage,),
    "learn calibrate": (schema.CalibrateRequest, schema.CalibrateReply),
    "offer": (schema.OfferMessage,), "execute": (schema.ExecuteRequest, schema.ExecuteReply),
    "execution": (schema.ExecutionEvent,), "command": (schema.CommandMessage,),
    "supervisor": (schema.Supervision, schema.ServiceState),
}


def _sections() -> dict[str, str]:
    text = README.read_text(encoding="utf-8")
    part = text[text.index("## Topics and payloads"):text.index("### Demonstration files")]
    chunks = re.split(r"^#### (.+)$", part, flags=re.M)
    return {name.strip(): body for name, body in zip(chunks[1::2], chunks[2::2])}


def _examples(body: str) -> list[dict]:
    """Every JSON object of a section (code blocks and inline code) with ``"v"``; placeholders emptied."""
    blocks = re.findall(r"```json\n(.*?)```", body, flags=re.S) + re.findall(r"`(\{\"v\".*?\})`", body, flags=re.S)
    out = []
    for block in blocks:
        block = re.sub(r"\[demo document, \.\.\.\]|\[\.\.\.\]", "[]", block)
        doc = json.loads(block)
        if "v" in doc:
            out.append(doc)
    return out


def _unknown_keys(value, node, defs, path="") -> list[str]:
    """Keys of ``value`` that the JSON schema ``node`` does not define (recursively)."""
    if "$ref" in node:
        node = defs[node["$ref"].rsplit("/", 1)[1]]
    if "anyOf" in node:
        return min((_unknown_keys(value, n, defs, path) for n in node["anyOf"]), key=len)
    if isinstance(value, dict) and "properties" in node:
        bad = [f"{path}.{k}" for k in value if k not in node["properties"]]
        return bad + [b for k, v in value.items() if k in node["properties"]
                      for b in _unknown_keys(v, node["properties"][k], defs, f"{path}.{k}")]
    if isinstance(value, dict) and isinstance(node.get("additionalProperties"), dict):
        return [b for k, v in value.items() for b in _unknown_keys(v, node["additionalProperties"], defs, f"{path}.{k}")]
    if isinstance(value, list) and "items" in node:
        return [b for i, v in enumerate(value) for b in _unknown_keys(v, node["items"], defs, f"{path}[{i}]")]
    return []


def _schema(type_) -> tuple[dict, dict]:
    doc = msgspec.json.schema(type_, schema_hook=schema_hook)
    defs = doc["$defs"]
    return defs[doc["$ref"].rsplit("/", 1)[1]], defs


def test_every_payload_has_a_readme_section():
    assert set(SECTIONS) == set(_sections())
    assert {t for types in SECTIONS.values() for t in types if t is not Demo} >= set(schema.PAYLOADS) - {schema.Stats}


@pytest.mark.parametrize("name", sorted(SECTIONS))
def test_readme_examples_use_only_fields_of_the_structs(name):
    examples = _examples(_sections()[name])
    assert examples, f"section {name!r} has no JSON example"
    for doc in examples:
        misses = [_unknown_keys(doc, *_schema(t)) for t in SECTIONS[name]]
        assert min(misses, key=len) == [], f"{name}: {doc} has fields no Struct of {SECTIONS[name]} defines"


@pytest.mark.parametrize("name", sorted(SECTIONS))
def test_every_field_of_the_structs_is_in_the_readme(name):
    body = _sections()[name]
    for type_ in SECTIONS[name]:
        node, _ = _schema(type_)
        missing = [k for k in node["properties"] if f'"{k}"' not in body and f"`{k}`" not in body]
        assert missing == [], f"{type_.__name__}: fields {missing} are not documented in README section {name!r}"


def test_stats_row_lists_the_stats_fields():
    text = README.read_text(encoding="utf-8")
    row = next(line for line in text.splitlines() if line.startswith("| `pft/stats/"))
    node, _ = _schema(schema.Stats)
    assert [k for k in node["properties"] if f'"{k}"' not in row] == []
