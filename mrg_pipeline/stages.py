"""``python -m mrg_pipeline.stages``: list every registered stage with its ports and config fields."""

from __future__ import annotations

import argparse
import dataclasses
import json

from .registry import load_plugins


def describe() -> list[dict]:
    stages = []
    for spec in load_plugins().all():
        stages.append({
            "name": spec.name,
            "version": spec.version,
            "module": spec.func.__module__,
            "description": spec.description,
            "inputs": {port: kind.__name__ for port, kind in spec.inputs.items()},
            "optional_inputs": list(spec.optional_inputs),
            "fan_in": list(spec.fan_in),
            "outputs": {port: kind.__name__ for port, kind in spec.outputs.items()},
            "source_files": list(spec.source_files),
            "moved_fields": dict(spec.moved_fields),
            "config": [
                {
                    "name": f.name,
                    "type": getattr(f.type, "__name__", str(f.type)),
                    "default": _default(f),
                    "in_cache_key": f.metadata.get("cache_key", True),
                }
                for f in dataclasses.fields(spec.config)
            ],
        })
    return stages


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
        return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
    return None


def render(stages: list[dict]) -> str:
    lines = []
    for s in stages:
        lines.append(f"{s['name']}@{s['version']}  ({s['module']})")
        if s["description"]:
            lines.append(f"    {s['description']}")
        inputs = ", ".join(f"{p}: {'list[' + t + ']' if p in s['fan_in'] else t}{'?' if p in s['optional_inputs'] else ''}"
                           for p, t in s["inputs"].items())
        lines.append(f"    inputs:  {inputs or '(none: source stage)'}")
        lines.append(f"    outputs: {', '.join(f'{p}: {t}' for p, t in s['outputs'].items())}")
        for field in s["config"]:
            flag = "" if field["in_cache_key"] else "  [not in cache key]"
            if field["name"] in s["source_files"]:  # a file the stage reads: its content is keyed
                flag = ("  [the path and the file's content in cache key]" if field["in_cache_key"]
                        else "  [the file's content in cache key, not the path]")
            default = json.dumps(field["default"]) if not isinstance(field["default"], dict) else "{...}"
            lines.append(f"    - {field['name']}: {field['type']} = {default}{flag}")
        for old, new in s["moved_fields"].items():
            lines.append(f"    - {old}: moved to {new}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true", help="print machine-readable JSON")
    args = parser.parse_args(argv)
    stages = describe()
    print(json.dumps(stages, indent=2, default=str) if args.json else render(stages))


if __name__ == "__main__":
    main()
