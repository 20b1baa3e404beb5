"""Property-based fuzzing of everything a client can send: the play websocket (hypothesis) and
the REST API from its OpenAPI schema (schemathesis). The server must answer every bad message
with a clear error, never fail with a server error, and keep every session ticking."""

from __future__ import annotations

import json
import time
from types import SimpleNamespace

import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from schemathesis.specs.openapi.checks import response_schema_conformance

from herding.record import read_trial
from server.app import create_app
from server.clock import MAX_BEHIND_S
from server.messages import parse_client_message
from server.sockets import MAX_MESSAGE_BYTES
from tests.serverkit import TOKEN, Player, options, protocol, serve_in_subprocess, start_session

KINDS = ["hello", "key", "pointer", "gamepad", "release", "start", "ping", "jump", "", "KEY"]
FIELDS = ["type", "key", "down", "t", "x", "y", "aspect", "extra"]
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.sampled_from(["up", "down", "left", "right", "space"]),
)
JSON = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.text(max_size=5), inner, max_size=4), max_leaves=10)


@st.composite
def messages(draw) -> str | bytes:
    """Text that looks like a message more or less, oversized text, or binary."""
    form = draw(st.sampled_from(["valid", "object", "object", "object", "text", "big",
                                 "bytes"]))
    if form == "valid":  # well-formed input of every kind, values drawn over their ranges
        t = draw(st.floats(0, 1e13))
        return json.dumps(draw(st.sampled_from([
            {"type": "key", "key": draw(st.sampled_from(["up", "down", "left", "right"])),
             "down": draw(st.booleans()), "t": t},
            {"type": "pointer", "x": draw(st.floats(-10, 10)), "y": draw(st.floats(-10, 10)),
             "t": t},
            {"type": "pointer", "x": None, "y": None, "t": t},
            {"type": "gamepad", "x": draw(st.floats(-1, 1)), "y": draw(st.floats(-1, 1)),
             "t": t},
            {"type": "release", "t": t},
            {"type": "hello", "aspect": draw(st.floats(0.06, 19.9))},
        ])))
    if form == "text":
        return draw(st.text(max_size=200))
    if form == "bytes":
        return draw(st.binary(min_size=1, max_size=64))
    obj = {"type": draw(st.sampled_from(KINDS))}
    for name in draw(st.lists(st.sampled_from(FIELDS), max_size=5, unique=True)):
        obj[name] = draw(JSON)
    if form == "big":
        obj["pad"] = "x" * draw(st.integers(MAX_MESSAGE_BYTES, 4 * MAX_MESSAGE_BYTES))
    return json.dumps(obj, allow_nan=True)


def is_valid(msg: str | bytes) -> bool:
    """Whether the server should take the message (the schema's own verdict)."""
    if isinstance(msg, bytes) or len(msg) > MAX_MESSAGE_BYTES:
        return False
    try:
        m = parse_client_message(msg)
    except ValidationError:
        return False
    return not (m.type == "pointer" and (m.x is None) != (m.y is None))


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    """A server in its own process (the fuzzer's work must not share its interpreter lock)
    with two sessions: one fuzzed, one played normally beside it."""
    tmp = tmp_path_factory.mktemp("fuzz")
    proto = tmp / "short.toml"
    # Trials far longer than the test: they end when it closes its players, not by a clock
    # that a loaded machine could outrun.
    proto.write_text(protocol("dpmp", 1, 3600.0))
    # A short grace period: the closed players' trials are kept (aborted) soon after.
    proc, base, _ = serve_in_subprocess(proto, tmp / "recordings", "--grace", "1")
    opts = SimpleNamespace(recordings=tmp / "recordings")
    try:
        quiet = Player(base, start_session(base, protocol="short"))
        quiet.send({"type": "start"})
        quiet.state("running")
        fuzzed = Player(base, start_session(base, protocol="short", participant="F1"))
        fuzzed.send({"type": "start"})
        fuzzed.state("running")
        yield base, opts, quiet, fuzzed
    finally:
        proc.terminate()
        proc.wait(30)


def test_every_bad_message_gets_a_clear_error_and_every_session_keeps_ticking(running):
    _base, opts, quiet, fuzzed = running
    counts = {"messages": 0, "invalid": 0}

    @settings(max_examples=400, deadline=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(msg=messages())
    def one_message(msg):
        valid = is_valid(msg)
        counts["messages"] += 1
        counts["invalid"] += not valid
        fuzzed.send(msg)
        stamp = time.monotonic()
        fuzzed.send({"type": "ping", "t": stamp})  # the reply to it ends this message's replies
        errors = []
        while True:
            reply = fuzzed.wait(lambda m: m["type"] in ("error", "pong"), timeout=10)
            if reply["type"] == "pong" and reply["t"] == stamp:
                break
            if reply["type"] == "error":
                errors.append(reply["message"])
        if valid:
            assert not errors, (msg, errors)
        else:
            assert len(errors) == 1 and len(errors[0]) > 10, (msg, errors)
        if not valid:
            time.sleep(0.05)  # within the 20 error replies a second a connection is given

    one_message()
    assert counts["messages"] >= 400
    assert 200 < counts["invalid"] < counts["messages"] - 20  # both kinds ran
    for p in (quiet, fuzzed):
        status = p.wait(lambda m: m.get("type") == "status" and "frame" in m, timeout=10)
        assert status["state"] == "running"
    for p in (quiet, fuzzed):
        p.close()
    deadline = time.monotonic() + 120  # the grace period, then the abort: wait for the files
    while len(list(opts.recordings.rglob("*.jsonl.gz"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    worst = 0.0
    paths = list(opts.recordings.rglob("*.jsonl.gz"))
    assert len(paths) == 2  # the fuzzed session and its neighbour
    for path in paths:
        trial = read_trial(path)
        late = trial.tick_s[1:, 1] - trial.tick_s[1:, 0]
        assert trial.outcome["ended"] == "aborted" and trial.frames > 50 * 5
        # no frame is missing, and any lateness is flagged, never silent (how late a tick
        # runs depends on the machine's load, so it is reported, not asserted)
        lost = trial.outcome["schedule_lost_s"]
        assert (lost > 0) == (late.max() > MAX_BEHIND_S) and lost >= 0
        if lost > 0 or late.max() > 0.02:
            assert trial.outcome["fell_behind"]
        assert np.array_equal(trial.time_s, np.arange(trial.frames) * 0.02)  # every frame
        worst = max(worst, late.max())
    print(f"\nwebsocket fuzzing: {counts['messages']} messages, {counts['invalid']} invalid, "
          f"all answered; both sessions ran every frame, worst tick lateness "
          f"{worst * 1e3:.1f} ms")


# ------------------------------------------------------------------------------ REST
@pytest.fixture(scope="module")
def rest_app(tmp_path_factory):
    """An app (not served: schemathesis calls it in-process) with a one-trial protocol."""
    app = create_app(options(tmp_path_factory.mktemp("rest"),
                             [protocol("dpmp", 1, 1.0)]))
    yield app
    app.state.coplay.close()


def test_the_rest_api_never_fails_and_answers_as_its_schema_says(rest_app, capsys):
    """Every operation of the OpenAPI schema, with and without the token: no server error,
    and every answer matches the response model its status documents."""
    schema = schemathesis.openapi.from_asgi(f"/openapi.json?token={TOKEN}", rest_app)
    counts = {"requests": 0, "operations": 0}
    for result in schema.get_all_operations():
        operation = result.ok()
        counts["operations"] += 1

        @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
        @given(case=operation.as_strategy())
        def one_case(case):
            for token in (None, TOKEN):
                headers = {"Authorization": f"Bearer {token}"} if token else {}
                response = case.call(headers=headers)
                counts["requests"] += 1
                # 503 is the server full of sessions, said as such; anything else 5xx is a fault
                bad = response.status_code >= 500 and not (
                    response.status_code == 503 and "full" in response.text)
                assert not bad, (case.method, case.formatted_path, response.status_code,
                                 response.text)
                case.validate_response(response, checks=[response_schema_conformance])

        one_case()
    assert counts["operations"] >= 8 and counts["requests"] > 100
    with capsys.disabled():
        print(f"\nREST fuzzing: {counts['requests']} requests over {counts['operations']} "
              "operations from the OpenAPI schema, no server error, every answer as documented")
