"""Turn pydantic validation errors into messages that name the field and the rule."""

from __future__ import annotations

from typing import Any

_BODY_PREFIXES = ("body", "query", "path", "header", "cookie")


def _field_name(loc: tuple[Any, ...] | list[Any]) -> str:
    names = [str(part) for part in loc if isinstance(part, str) and part not in _BODY_PREFIXES]
    # Discriminated unions add the tag (e.g. "constant") as a loc element; the field is
    # still the last real name.
    return names[-1] if names else "body"


def _plain(value: Any) -> Any:
    # "must be > 0", not "must be > 0.0"
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _rule(error: dict[str, Any]) -> str:
    kind = error.get("type", "")
    ctx = {k: _plain(v) for k, v in (error.get("ctx") or {}).items()}
    msg = str(error.get("msg", "is invalid"))
    table = {
        "greater_than": lambda: f"must be > {ctx.get('gt')}",
        "greater_than_equal": lambda: f"must be >= {ctx.get('ge')}",
        "less_than": lambda: f"must be < {ctx.get('lt')}",
        "less_than_equal": lambda: f"must be <= {ctx.get('le')}",
        "missing": lambda: "is required",
        "int_parsing": lambda: "must be an integer",
        "int_type": lambda: "must be an integer",
        "int_from_float": lambda: "must be a whole number",
        "float_parsing": lambda: "must be a number",
        "float_type": lambda: "must be a number",
        "finite_number": lambda: "must be a finite number",
        "bool_parsing": lambda: "must be true or false",
        "bool_type": lambda: "must be true or false",
        "string_type": lambda: "must be a string",
        "string_too_short": lambda: f"must be at least {ctx.get('min_length')} characters",
        "string_too_long": lambda: f"must be at most {ctx.get('max_length')} characters",
        "string_pattern_mismatch": lambda: f"must match {ctx.get('pattern')}",
        "too_short": lambda: f"must have at least {ctx.get('min_length')} items",
        "too_long": lambda: f"must have at most {ctx.get('max_length')} items",
        "list_type": lambda: "must be a list",
        "dict_type": lambda: "must be an object",
        "model_type": lambda: "must be an object",
        "model_attributes_type": lambda: "must be an object",
        "extra_forbidden": lambda: "is not allowed",
        "literal_error": lambda: f"must be one of {ctx.get('expected')}",
        "enum": lambda: f"must be one of {ctx.get('expected')}",
        "union_tag_invalid": lambda: f"must be one of {ctx.get('expected_tags')}",
        "union_tag_not_found": lambda: f"is required (one of {ctx.get('expected_tags', '')})".replace(" ()", ""),
        "datetime_parsing": lambda: "must be an ISO 8601 date-time",
        "datetime_type": lambda: "must be an ISO 8601 date-time",
        "json_invalid": lambda: "is not valid JSON",
        "uuid_parsing": lambda: "must be a UUID",
    }
    if kind in table:
        return table[kind]()
    if kind in ("value_error", "assertion_error"):
        for prefix in ("Value error, ", "Assertion failed, "):
            if msg.startswith(prefix):
                msg = msg[len(prefix):]
        return msg
    return msg[0].lower() + msg[1:] if msg else "is invalid"


def describe_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per error: ``loc``, ``field``, ``msg`` ("m1 must be > 0") and ``type``."""
    described = []
    locs = [tuple(e.get("loc", ())) for e in errors]
    for error in errors:
        loc = list(error.get("loc", ()))
        here = tuple(loc)
        if error.get("type") == "too_short" and any(o[: len(here)] == here and len(o) > len(here) for o in locs):
            continue  # pydantic also counts the invalid items as missing; the item errors say more
        field = _field_name(loc)
        rule = _rule(error)
        # A validator may already have written "<field> <rule>"; don't say the field twice.
        msg = rule if rule.startswith(field + " ") else f"{field} {rule}"
        described.append({"loc": loc, "field": field, "msg": msg, "type": error.get("type", "")})
    return described
