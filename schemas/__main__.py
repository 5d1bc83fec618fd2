"""Print every schema as Markdown: ``python -m mobjaverse_schemas``."""

from . import SCHEMA_VERSION, SCHEMAS, describe

if __name__ == "__main__":
    for name, schema in SCHEMAS.items():
        print(f"## `{name}` (schema {SCHEMA_VERSION})\n\n{describe(schema)}\n")
