"""Versioned JSON Schemas of event payloads, validation on append, upcasting on read.

A schema folder holds ``<EventType>/v<N>.json``. Versions of a type are contiguous from 1;
every version but the latest needs an upcaster ``vN -> vN+1`` (a function on the payload
dict), so that readers always see the latest shape while the log keeps what was written.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jsonschema_rs
import orjson

from store.errors import SchemaError

Upcaster = Callable[[dict[str, Any]], dict[str, Any]]
"""Turns a payload of version N into one of version N + 1."""

_VERSION_FILE_RE = re.compile(r"^v([1-9][0-9]*)\.json$")


class SchemaRegistry:
    """All known event types, their schema versions and upcasters.

    Args:
        schemas: ``{event_type: {version: json_schema}}``.
        upcasters: ``{(event_type, from_version): function}``.
    """

    def __init__(
        self,
        schemas: Mapping[str, Mapping[int, Mapping[str, Any]]],
        upcasters: Mapping[tuple[str, int], Upcaster] | None = None,
    ) -> None:
        upcasters = dict(upcasters or {})
        self._schemas: dict[str, dict[int, Mapping[str, Any]]] = {}
        self._validators: dict[tuple[str, int], Any] = {}
        self._text_validators: dict[tuple[str, int], Any] = {}
        self._latest: dict[str, int] = {}
        for event_type, versions in schemas.items():
            numbers = sorted(versions)
            if numbers != list(range(1, len(numbers) + 1)):
                raise SchemaError(
                    f"{event_type}: schema versions must run 1..N without gaps, got {numbers}"
                )
            for version in numbers:
                schema = versions[version]
                if not jsonschema_rs.meta.is_valid(dict(schema)):
                    raise SchemaError(f"{event_type} v{version}: not a valid JSON Schema")
                self._validators[(event_type, version)] = jsonschema_rs.validator_for(dict(schema))
            self._schemas[event_type] = dict(versions)
            self._latest[event_type] = numbers[-1]
            for version in numbers[:-1]:
                if (event_type, version) not in upcasters:
                    raise SchemaError(f"{event_type}: v{version} has no upcaster to v{version + 1}")
        unknown = [key for key in upcasters if key[0] not in self._latest]
        if unknown:
            raise SchemaError(f"upcasters for unknown event types: {sorted(unknown)}")
        self._upcasters = upcasters

    @classmethod
    def from_dir(
        cls, root: Path | str, upcasters: Mapping[tuple[str, int], Upcaster] | None = None
    ) -> SchemaRegistry:
        """Load ``root/<EventType>/v<N>.json``."""
        root = Path(root)
        if not root.is_dir():
            raise SchemaError(f"schema folder {root} does not exist")
        schemas: dict[str, dict[int, Mapping[str, Any]]] = {}
        for type_dir in sorted(p for p in root.iterdir() if p.is_dir()):
            for file in sorted(type_dir.iterdir()):
                match = _VERSION_FILE_RE.match(file.name)
                if not match:
                    raise SchemaError(f"{file}: schema files are named v<N>.json")
                try:
                    schema = json.loads(file.read_text(encoding="utf-8"))
                except (OSError, ValueError) as error:
                    raise SchemaError(f"{file}: cannot read JSON Schema ({error})") from error
                schemas.setdefault(type_dir.name, {})[int(match.group(1))] = schema
        return cls(schemas, upcasters)

    @property
    def event_types(self) -> list[str]:
        return sorted(self._latest)

    def latest(self, event_type: str) -> int:
        """Latest schema version of ``event_type``."""
        try:
            return self._latest[event_type]
        except KeyError:
            raise SchemaError(
                f"unknown event type {event_type!r} (known: {', '.join(self.event_types)})"
            ) from None

    def _check_version(self, event_type: str, version: int) -> None:
        latest = self.latest(event_type)
        if version > latest:
            raise SchemaError(
                f"{event_type} v{version} is newer than this program knows (up to v{latest}); "
                "upgrade it"
            )
        if version < 1:
            raise SchemaError(f"{event_type}: schema_version must be >= 1, got {version}")

    def validate(self, event_type: str, version: int, payload: Any) -> Any:
        """Check ``payload``; return it, or its plain-JSON form if it held numpy values.

        Raises:
            SchemaError: unknown type or version, or a payload that does not match.
        """
        return self.validator(event_type, version)(payload)

    def is_valid_function(self, event_type: str, version: int) -> Callable[[Any], bool]:
        """The raw ``is_valid`` of a compiled schema (raises ValueError on numpy values)."""
        self._check_version(event_type, version)
        return self._validators[(event_type, version)].is_valid

    def validator(self, event_type: str, version: int) -> Callable[[Any], Any]:
        """The checking function ``validate`` uses, looked up once for a whole batch."""
        self._check_version(event_type, version)
        validator = self._validators[(event_type, version)]
        is_valid = validator.is_valid

        def check(payload: Any) -> Any:
            try:
                ok = is_valid(payload)
            except ValueError:
                # numpy scalars and arrays: validate what will be stored, their JSON form.
                payload = orjson.loads(orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY))
                ok = is_valid(payload)
            if not ok:
                error = next(iter(validator.iter_errors(payload)))
                where = "/" + "/".join(str(part) for part in error.instance_path)
                message = error.message
                if len(message) > 300:  # the message quotes the value, which may be huge
                    message = f"{message[:150]} ... {message[-120:]}"
                raise SchemaError(f"{event_type} v{version} payload invalid at {where}: {message}")
            return payload

        return check

    def schema(self, event_type: str, version: int) -> Mapping[str, Any]:
        """The JSON Schema of one version of an event type."""
        self._check_version(event_type, version)
        return self._schemas[event_type][version]

    def validate_text(self, event_type: str, version: int, text: str) -> None:
        """Check a payload given as JSON text, without building its Python objects (ten
        times cheaper, for reading a whole log back: `store verify`).

        Raises:
            SchemaError: as `validate`, or text that is not JSON.
        """
        key = (event_type, version)
        validator = self._text_validators.get(key)
        if validator is None:
            self._check_version(event_type, version)
            validator = jsonschema_rs.JsonTextValidator(dict(self._schemas[event_type][version]))
            self._text_validators[key] = validator
        try:
            ok = validator.is_valid(text)
        except ValueError:
            ok = False
        if not ok:  # the objects' check words the error
            try:
                payload = orjson.loads(text)
            except orjson.JSONDecodeError as error:
                raise SchemaError(f"{event_type} v{version} payload is not JSON ({error})"
                                  ) from None
            self.validate(event_type, version, payload)
            raise SchemaError(f"{event_type} v{version} payload invalid")

    def upcast(self, event_type: str, version: int, payload: dict[str, Any]) -> tuple[int, dict]:
        """Bring ``payload`` from ``version`` to the latest; returns ``(latest, payload)``."""
        self._check_version(event_type, version)
        latest = self._latest[event_type]
        while version < latest:
            payload = self._upcasters[(event_type, version)](payload)
            version += 1
        return version, payload
