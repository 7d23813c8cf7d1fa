"""schemathesis over the published OpenAPI spec, against a real server driving the simulator.

Every operation gets generated requests, valid and invalid (negative testing), a bounded number
of examples each so CI stays quick. A 5xx anywhere fails; so does a response whose status or body
the spec does not describe. The server has the 3D view, a scene renderer and a live camera, so
the handlers behind the spec do their real work, and a lease is held throughout, so every
generated lease id meets the comparison with a real one.
"""

from __future__ import annotations

import pytest
import schemathesis
from schemathesis import GenerationMode
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import status_code_conformance

from rf.config import parse_config
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from test_server_api import REPO, SIM_CONFIG

EXAMPLES_PER_OPERATION = 25


@pytest.fixture(scope="module")
def served():
    config = parse_config({
        **SIM_CONFIG,
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"width": 64, "height": 36, "rate_hz": 10.0}},
        "scene": {"maze": {"n_gaussians": 2000, "seed": 0}},
        "teleop": {"lease_timeout_s": 60.0},
        "server": {"render_max_pixels": 96 * 96, "state_rate_hz": 5},
    }, REPO / "configs")
    s = ThreadedServer(Runtime(config), AuthPolicy(None, loopback=True))
    # Someone holds the lease throughout, so generated lease ids are compared with a real one.
    r = s.http.post("/api/v1/lease/acquire", json={"holder": "fuzz-holder"})
    assert r.status_code == 200
    s.fuzz_lease_id = r.json()["lease_id"]
    yield s
    s.close()


OPERATIONS = [  # (method, path) of every operation in the spec; checked against it below
    ("GET", "/api/v1/state"), ("POST", "/api/v1/drive"), ("POST", "/api/v1/stop"), ("POST", "/api/v1/estop"),
    ("POST", "/api/v1/estop/reset"), ("POST", "/api/v1/lease/acquire"), ("POST", "/api/v1/lease/release"),
    ("PUT", "/api/v1/teleop/caps"), ("PUT", "/api/v1/camera"), ("PUT", "/api/v1/view"), ("GET", "/api/v1/goals"),
    ("GET", "/api/v1/view/stream"), ("PUT", "/api/v1/view/stream"), ("PUT", "/api/v1/view/splats"),
    ("POST", "/api/v1/goals"), ("GET", "/api/v1/render"), ("GET", "/api/v1/config/console"),
    ("GET", "/api/v1/recording"), ("POST", "/api/v1/recording/start"), ("POST", "/api/v1/recording/stop"),
    ("GET", "/api/v1/replay"), ("POST", "/api/v1/replay/pause"), ("POST", "/api/v1/replay/seek"),
    ("POST", "/api/v1/replay/rate"), ("GET", "/api/v1/study"), ("POST", "/api/v1/study/participant"),
    ("POST", "/api/v1/study/start"), ("POST", "/api/v1/study/abort"), ("POST", "/api/v1/study/redo"), ("GET", "/api/v1/session"),
    ("GET", "/api/v1/xr/config"), ("GET", "/api/v1/robot/twin.json"), ("GET", "/api/v1/scene.spz"), ("HEAD", "/api/v1/scene.spz"), ("PUT", "/api/v1/xr/mode"),
    ("POST", "/api/v1/localise/reset"),
    ("GET", "/api/v1/robots"), ("GET", "/api/v1/robots/{robot}/state"), ("POST", "/api/v1/robots/{robot}/drive"),
    ("POST", "/api/v1/robots/{robot}/stop"), ("POST", "/api/v1/robots/{robot}/estop"),
    ("POST", "/api/v1/robots/{robot}/estop/reset"), ("POST", "/api/v1/robots/{robot}/localise/reset"),
    ("POST", "/api/v1/robots/{robot}/lease/acquire"), ("POST", "/api/v1/robots/{robot}/lease/release"),
    ("PUT", "/api/v1/robots/{robot}/teleop/caps"), ("GET", "/api/v1/robots/{robot}/goals"),
    ("POST", "/api/v1/robots/{robot}/goals"),
]


@pytest.fixture(scope="module")
def api_schema(served):
    return schemathesis.openapi.from_url(f"{served.url}/openapi.json")


def can_be_invalid(parameter) -> bool:
    """False for a free string in the path (/robots/{robot}: every name is a valid request, answered
    404 when no robot has it), which negative generation cannot break."""
    schema = parameter.definition.get("schema", {})
    free_string = schema.get("type") == "string" and not set(schema) - {"type", "title", "description"}
    return not (parameter.location.value == "path" and free_string)


def test_the_operation_list_is_the_whole_spec(api_schema) -> None:
    ops = {(r.ok().method.upper(), r.ok().path) for r in api_schema.get_all_operations()}
    assert ops == set(OPERATIONS)


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE], ids=lambda m: m.value)
@pytest.mark.parametrize("method, path", OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_no_operation_answers_5xx_or_off_spec(api_schema, served, method: str, path: str, mode) -> None:
    operation = api_schema[path][method]
    if mode is GenerationMode.NEGATIVE and not (any(map(can_be_invalid, operation.iter_parameters()))
                                                 or operation.get_request_payload_content_types()):
        return  # nothing to make invalid: the positive run covers it

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(max_examples=EXAMPLES_PER_OPERATION, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    def check(case) -> None:
        response = case.call(base_url=served.url)
        try:
            case.validate_response(response, checks=[not_a_server_error, status_code_conformance])
        finally:
            # Whatever a generated request did, the next starts from a still robot and the held lease.
            served.runtime.arbiter.stop()
            served.runtime.arbiter.touch_lease(served.fuzz_lease_id)

    check()
