"""What researchers send, checked once for the admin API and the dashboard's forms alike:
the API reads these models from JSON or the query, the pages from their forms, so both
accept and refuse the same values with the same messages. And what the admin API answers:
each JSON route's response model, the contract its OpenAPI schema publishes.

Each domain's models stand beside its service (``app/services/*/schemas.py``); here is
what they share: the answers' base model and the types of their values."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, WithJsonSchema

# -- responses -------------------------------------------------------------------------------
#
# What each admin route answers, as its OpenAPI schema gives it. The services build plain
# dicts; each route validates its dict against its model here, serialised without the
# optional keys the service left out (``response_model_exclude_unset``), so the JSON is the
# service's own. A key a service adds without its model is refused (a 500, which fails the
# tests), never dropped.


# A number as the service computed it: int | float keeps an int an int (a float field would
# write 2 as 2.0); JSON Schema's "number" covers both.
Number = Annotated[int | float, WithJsonSchema({"type": "number"})]
# An instant as the services write it: ISO 8601 text (``datetime.isoformat``), UTC.
Instant = Annotated[str, WithJsonSchema({"type": "string", "format": "date-time"})]
# JSON stored as given (an event's data, a planned demonstration's fit and checks, the
# stimulus bundle's statistics): its keys are the writer's, not this API's.
Stored = dict[str, Any]


class Out(BaseModel):
    """An admin answer. A key that a service returns and its model does not declare is
    kept in the answer (a researcher's page never fails on it) and fails
    tests/app/test_admin_schemas.py, which checks every answer against its schema."""

    model_config = ConfigDict(extra="allow")
