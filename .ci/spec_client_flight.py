"""Drive one whole session through the Python client that
openapi-python-client generated from openapi/openapi.json (.ci/spec-checks.sh):
create, legs until the session stops (converged or its max legs), read,
export; then a seed above 2^53 as a decimal string. Usage: BASE_URL [API_KEY]
(the key is sent as `Authorization: Bearer`, as the spec's `bearer` scheme says).
Exits non-zero on any unexpected answer."""

import json
import math
import random
import sys

from rssi_locator_client import AuthenticatedClient, Client
from rssi_locator_client.api.legs import leg_create
from rssi_locator_client.api.sessions import session_create, session_export, session_get
from rssi_locator_client.models import (
    LegCreate,
    LegOutcomeView,
    SampleDto,
    SamplePosition,
    SessionCreate,
    SessionExport,
    SessionView,
    StartPosition,
    TerminationSettings,
)

BASE = sys.argv[1]
KEY = sys.argv[2] if len(sys.argv) > 2 else None
# A simulated source and the channel model's defaults (docs/METHOD.md).
SOURCE_M = (200.0, 150.0, 0.0)
POWER_DBM = -20.0
A, B = 2.772, -0.04724
SIGMA_DB = 1.0
MAX_LEGS = 12
rng = random.Random(7)


def rssi_dbm(x, y, z):
    d = max(math.dist((x, y, z), SOURCE_M), 1.0)
    return POWER_DBM - 10 * A * z**B * math.log10(d) + rng.gauss(0.0, SIGMA_DB)


def leg_samples(start, end, spacing_m, altitude_m):
    length = math.dist(start, end)
    steps = max(int(length // spacing_m), 3)
    samples = []
    for k in range(steps + 1):
        t = k / steps
        x = start[0] + t * (end[0] - start[0])
        y = start[1] + t * (end[1] - start[1])
        samples.append(
            SampleDto(
                position=SamplePosition(x_m=x, y_m=y, z_m=altitude_m),
                rssi_dbm=rssi_dbm(x, y, altitude_m),
            )
        )
    return samples


def expect(response, status, kind):
    if response.status_code != status or not isinstance(response.parsed, kind):
        sys.exit(f"expected {status} {kind.__name__}, got {response.status_code}: {response.content[:500]!r}")
    return response.parsed


client = AuthenticatedClient(base_url=BASE, token=KEY) if KEY else Client(base_url=BASE)
view = expect(
    session_create.sync_detailed(
        client=client,
        body=SessionCreate(
            uav_id="python-client-1",
            start=StartPosition(x_m=-300.0, y_m=250.0),
            termination=TerminationSettings(max_legs=MAX_LEGS),
            seed=42,
        ),
    ),
    201,
    SessionView,
)
assert view.seed == 42, view.seed
flight = view.config.flight
position = (view.start.x_m, view.start.y_m)
waypoint = (view.first_waypoint.x_m, view.first_waypoint.y_m)
legs = 0
status = view.status.value
while status == "active":
    legs += 1
    outcome = expect(
        leg_create.sync_detailed(
            view.id,
            client=client,
            body=LegCreate(
                sequence=legs,
                samples=leg_samples(position, waypoint, flight.sample_spacing_m, flight.altitude_m),
            ),
        ),
        201,
        LegOutcomeView,
    )
    status = outcome.status.value
    if status == "active":
        position = waypoint
        waypoint = (outcome.next_waypoint.x_m, outcome.next_waypoint.y_m)
    assert legs <= MAX_LEGS, "the session did not stop at its max legs"

read = expect(session_get.sync_detailed(view.id, client=client), 200, SessionView)
assert read.legs_ingested == legs and read.status.value == status, (read.legs_ingested, read.status)
# The export's 200 answer is declared for every ?format= (session export and
# map documents), so the generated client does not decode it into
# SessionExport (an open gap, docs/RELIABILITY.md): read its JSON instead.
raw_export = session_export.sync_detailed(view.id, client=client)
assert raw_export.status_code == 200, raw_export
export = SessionExport.from_dict(json.loads(raw_export.content))
assert export.format_.value == "rssi-locator.session-export/1" or str(export.format_) == "rssi-locator.session-export/1", export.format_
assert len(export.legs) == legs and export.request.seed == 42
estimate = read.estimate.position
error_m = math.dist((estimate.x_m, estimate.y_m), SOURCE_M[:2])

big = expect(
    session_create.sync_detailed(
        client=client,
        body=SessionCreate(uav_id="python-client-2", start=StartPosition(x_m=0.0, y_m=0.0), seed="18446744073709551615"),
    ),
    201,
    SessionView,
)
assert big.seed == "18446744073709551615", big.seed
print(
    f"python client: session {view.id} {status} after {legs} legs, estimate {error_m:.1f} m from the source; "
    f"read and export agree; a seed of 2^64-1 round-trips as a string"
)
