def write_json_report(path, report: dict) -> None:
    """Write a benchmark's JSON report to ``path`` (folders created) and say where."""
    import json
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")
