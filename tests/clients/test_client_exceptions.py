"""status_error (a parser of any error response): the class per status, the body's fields, and no
crash whatever the body is (a proxy's HTML page, a truncated JSON, a foreign shape)."""

from __future__ import annotations

import json

import httpx
import igbt_client as ig
from hypothesis import given
from hypothesis import strategies as st
from igbt_client._exceptions import status_error

REQUEST = httpx.Request("POST", "http://127.0.0.1/experiments/AV1/measurements")
TABLE = {400: ig.BadRequestError, 401: ig.AuthenticationError, 403: ig.PermissionDeniedError, 404: ig.NotFoundError,
         405: ig.APIStatusError, 409: ig.ConflictError, 413: ig.PayloadTooLargeError,
         422: ig.UnprocessableEntityError, 429: ig.RateLimitError, 500: ig.InternalServerError,
         503: ig.InternalServerError, 504: ig.InternalServerError}


def response(status: int, content: bytes, **headers: str) -> httpx.Response:
    return httpx.Response(status, content=content, headers=headers, request=REQUEST)


def test_each_status_has_its_class_and_the_body_fields() -> None:
    body = {"error": {"type": "validation_error", "message": "Input should be greater than 0",
                      "field": "measurements[3].sigma", "details": [{"field": "measurements[3].sigma"}]}}
    for status, cls in TABLE.items():
        err = status_error(response(status, json.dumps(body).encode(), **{"X-Request-ID": "r1"}), attempts=2)
        assert type(err) is cls and err.status_code == status and err.attempts == 2
        assert (err.type, err.field, err.request_id) == ("validation_error", "measurements[3].sigma", "r1")
        assert str(err) == (f"{status} validation_error: Input should be greater than 0 "
                            "(field: measurements[3].sigma)")
        assert err.details == [{"field": "measurements[3].sigma"}] and err.response.status_code == status


def test_foreign_bodies_keep_a_useful_message() -> None:
    html = status_error(response(502, b"<html>Bad Gateway</html>"))
    assert isinstance(html, ig.InternalServerError) and html.type is None and "Bad Gateway" in html.message
    empty = status_error(response(429, b""))
    assert isinstance(empty, ig.RateLimitError) and empty.message == "Too Many Requests" and empty.field is None


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(), inner, max_size=3),
                           max_leaves=10)


@given(status=st.integers(400, 599),
       body=json_values | st.fixed_dictionaries({"error": json_values}) | st.fixed_dictionaries(
           {"error": st.fixed_dictionaries({}, optional={"type": json_values, "message": json_values,
                                                        "field": json_values, "details": json_values})}))
def test_any_json_body_maps_without_crashing(status: int, body: object) -> None:
    err = status_error(response(status, json.dumps(body).encode()))
    assert isinstance(err, ig.APIStatusError) and err.status_code == status and isinstance(err.message, str)
    assert err.type is None or isinstance(err.type, str)
    assert err.field is None or isinstance(err.field, str)
    assert isinstance(err, TABLE.get(status, ig.InternalServerError if status >= 500 else ig.APIStatusError))


@given(st.binary(max_size=200))
def test_any_bytes_map_without_crashing(raw: bytes) -> None:
    err = status_error(response(400, raw))
    assert isinstance(err, ig.BadRequestError) and isinstance(err.message, str)
