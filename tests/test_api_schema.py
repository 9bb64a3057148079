"""A bounded schemathesis run over the API's OpenAPI schema on a real dashboard: every answer must have a
status the schema documents for its route, the documented content type and body (`{"detail": string}` for
errors), and never a 5xx. Routes that move the arm or would stream forever are left out (approve and
reject a plan, stop and acknowledge, the picking mode, starting a calibration, its moves and the hover, the
event stream); the rest runs signed in as the
integrator with `MAX_EXAMPLES` generated requests per route (derandomised: the same requests every run)."""

from __future__ import annotations

import collections

import pytest
import schemathesis
from dashboard_helpers import TOKEN, make_server
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.config import SchemathesisConfig

pytestmark = pytest.mark.slow
BEARER = {"Authorization": f"Bearer {TOKEN}"}
LEFT_OUT = r"^/api/(picks/|robot/|mode$|events$|calibration/(start|moves/|hover))"
"""Motion (approve moves the arm; automatic mode approves by itself; a calibration started with approve_all
moves it, and so does an approved hover), Stop/Acknowledge, the endless SSE."""
MAX_EXAMPLES = 15
REFUSALS = ["400", "401", "403", "404", "409", "413", "422", "429"]
CONFIG = SchemathesisConfig.from_dict(
    {
        "checks": {"negative_data_rejection": {"expected-statuses": REFUSALS}},
        "operations": [
            {
                "include-path": "/api/vocabulary",
                "include-method": "PUT",
                "checks": {"positive_data_acceptance": {"enabled": False}},
            }
        ],
    }
)
"""A body that breaks the schema may also be refused for its size (413) before it is parsed. Category
names must be unique, which JSON Schema cannot say: a schema-valid vocabulary may get 422 (only that
route's schema-valid bodies may be refused)."""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("schema"))
    yield s
    s.close()


def test_every_route_answers_as_its_schema_says(server):
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json", headers=BEARER, config=CONFIG)
    operations = [op.ok() for op in schema.exclude(path_regex=LEFT_OUT).get_all_operations()]
    assert len(operations) >= 15, [op.label for op in operations]
    calls: list[str] = []
    for operation in operations:
        has_input = bool(operation.body or operation.query or operation.path_parameters)
        # Negative cases (data that breaks the schema) only exist for routes that take some.
        for mode in (
            (GenerationMode.POSITIVE, GenerationMode.NEGATIVE) if has_input else (GenerationMode.POSITIVE,)
        ):

            @given(case=operation.as_strategy(generation_mode=mode))
            @settings(
                max_examples=MAX_EXAMPLES,
                deadline=None,
                derandomize=True,
                database=None,
                suppress_health_check=list(HealthCheck),
            )
            def run(case) -> None:
                response = case.call_and_validate(headers=BEARER)
                calls.append(f"{case.operation.label} {response.status_code}")
                assert response.status_code < 500, (case.operation.label, response.text)

            run()
    answers = collections.Counter(c.rsplit(" ", 1)[1] for c in calls)
    print(f"\nschemathesis: {len(calls)} requests over {len(operations)} routes, answers {dict(answers)}")
    assert answers["200"] > len(operations), answers  # most routes were also used, not only refused
