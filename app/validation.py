"""Turn pydantic validation errors into messages that name the field and the rule.

``mass_conditions[0].m1 must be > 0``, not pydantic's "Input should be greater than 0":
the one wording used by the API's 422 bodies, the forms and the CLI.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import AfterValidator
from pydantic_core import PydanticCustomError

_REQUEST_PARTS = ("body", "query", "path", "header", "cookie")
# The tags of discriminated unions (mass laws, answer bodies): pydantic puts the tag into
# the error's location, where it is no field of the document.
_UNION_TAGS = (
    "constant",
    "exponential",
    "maneuverability",
    "performance",
    "weight_judgement",
    "weight_estimate",
    "interval_judgement",
)


def _plain(value: Any) -> Any:
    # "must be > 0", not "must be > 0.0"
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


_RULES = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "missing": "is required",
    "int_parsing": "must be an integer",
    "int_type": "must be an integer",
    "int_from_float": "must be a whole number",
    "float_parsing": "must be a number",
    "float_type": "must be a number",
    "finite_number": "must be a finite number",
    "bool_parsing": "must be true or false",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "string_too_short": "must be at least {min_length} characters",
    "string_too_long": "must be at most {max_length} characters",
    "string_pattern_mismatch": "must match {pattern}",
    "too_short": "must have at least {min_length} item(s)",
    "too_long": "must have at most {max_length} item(s)",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "dict_type": "must be an object",
    "model_type": "must be an object",
    "model_attributes_type": "must be an object",
    "extra_forbidden": "is not a field of this object",
    "literal_error": "must be one of {expected}",
    "enum": "must be one of {expected}",
    "union_tag_invalid": "must be one of {expected_tags}",
    "union_tag_not_found": "is required",
    "datetime_parsing": "must be an ISO 8601 date-time",
    "datetime_from_date_parsing": "must be an ISO 8601 date-time",
    "datetime_type": "must be an ISO 8601 date-time",
    "json_invalid": "is not valid JSON",
}


def field_path(loc: tuple[Any, ...] | list[Any]) -> str:
    """``("body", "protocol", "mass_conditions", 0, "constant", "m1")`` → ``protocol.mass_conditions[0].m1``."""
    parts: list[str] = []
    items = list(loc)
    if items and items[0] in _REQUEST_PARTS:
        items = items[1:]
    for item in items:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in _UNION_TAGS and (not parts or parts[-1].endswith("]")):
            continue  # a union's tag right after a list position or at the top: not a field
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "body"


def _rule(error: dict[str, Any]) -> str:
    ctx = {k: _plain(v) for k, v in (error.get("ctx") or {}).items()}
    template = _RULES.get(error.get("type", ""))
    if template is not None:
        try:
            return template.format(**ctx)
        except (KeyError, IndexError):
            pass
    msg = str(error.get("msg", "is invalid"))
    for prefix in ("Value error, ", "Assertion failed, "):
        msg = msg.removeprefix(prefix)
    return msg[:1].lower() + msg[1:] if msg else "is invalid"


def describe_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per error: ``loc``, ``field`` (dotted path), ``msg`` ("m1 must be > 0") and ``type``."""
    described = []
    locs = [tuple(e.get("loc", ())) for e in errors]
    for error in errors:
        loc = tuple(error.get("loc", ()))
        if error.get("type") == "too_short" and any(o[: len(loc)] == loc and len(o) > len(loc) for o in locs):
            continue  # pydantic also counts the invalid items as missing; the item errors say more
        field = field_path(loc)
        if error.get("type") in ("union_tag_invalid", "union_tag_not_found"):
            tag = str((error.get("ctx") or {}).get("discriminator", "")).strip("'\"")
            if tag:
                field = f"{field}.{tag}" if field != "body" else tag
        rule = _rule(error)
        msg = f"{field} {rule}"
        parent, _, last = field.rpartition(".")
        if rule.startswith(last + " "):  # a validator already wrote "<field> <rule>"
            msg = f"{parent}.{rule}" if parent else rule
        described.append({"loc": list(loc), "field": field, "msg": msg, "type": error.get("type", "")})
    return described


# --- text that may be stored --------------------------------------------------------------
# PostgreSQL refuses a NUL in a text or JSONB value (psycopg raises, the request was a 500);
# SQLite stores it and every reader downstream (CSV, a spreadsheet, a terminal) trips over
# it. Names (of experiments, tokens, rigs, who took consent) are shown on one line in
# lists, exports and the audit log: no control character at all, nor the invisible
# bidirectional overrides that make a name display as something else. Free text (a
# description, notes, a reason) may hold tabs and line breaks, nothing else below U+0020.
NUL_RULE = "must not contain a NUL character"
NAME_RULE = "must not contain control characters (line breaks, tabs, NUL, bidirectional overrides)"
TEXT_RULE = "must not contain control characters other than tab and line breaks"
_BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u2028\u2029")
_TEXT_ALLOWED = frozenset("\t\n\r")


def _is_control(ch: str) -> bool:
    code = ord(ch)
    return code < 0x20 or 0x7F <= code < 0xA0


def name_problem(value: str) -> str | None:
    """The rule ``value`` breaks as a name (one line, printable), or None."""
    if any(_is_control(ch) or ch in _BIDI_CONTROLS for ch in value):
        return NAME_RULE
    return None


def text_problem(value: str) -> str | None:
    """The rule ``value`` breaks as free text (tabs and line breaks allowed), or None."""
    if any(_is_control(ch) and ch not in _TEXT_ALLOWED for ch in value):
        return NUL_RULE if "\x00" in value else TEXT_RULE
    return None


def _name(value: str) -> str:
    rule = name_problem(value)
    if rule is not None:
        raise PydanticCustomError("control_character", rule)
    return value


def _text(value: str) -> str:
    rule = text_problem(value)
    if rule is not None:
        raise PydanticCustomError("control_character", rule)
    return value


#: A name shown on one line: no control characters (see `name_problem`).
Name = Annotated[str, AfterValidator(_name)]
#: Free text: tabs and line breaks, no other control character (see `text_problem`).
Text = Annotated[str, AfterValidator(_text)]


def find_nul(value: Any, loc: tuple[Any, ...] = ()) -> tuple[Any, ...] | None:
    """The location of the first string (or object key) in decoded JSON holding a NUL, or None."""
    if isinstance(value, str):
        return loc if "\x00" in value else None
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(key, str) and "\x00" in key:
                return (*loc, key)
            found = find_nul(item, (*loc, key))
            if found is not None:
                return found
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            found = find_nul(item, (*loc, index))
            if found is not None:
                return found
    return None


def printable(value: str | None, limit: int) -> str | None:
    """A client-supplied header (a User-Agent) fit to store: control characters dropped, cut to ``limit``."""
    if not value:
        return None
    kept = "".join(ch for ch in value if not _is_control(ch))[:limit]
    return kept or None
