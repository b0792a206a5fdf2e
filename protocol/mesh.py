"""Messages every service answers: health."""

from __future__ import annotations

from pydantic import Field

from protocol.common import Message


class HealthRequest(Message):
    """Ask a service how it is."""


class HealthReply(Message):
    service: str = Field(description="service kind, e.g. 'sim'")
    instance: str = Field(description="instance id, unique per process")
    version: str = Field(description="package version")
    uptime_s: float = Field(description="seconds since the service started")
    workspaces: list[str] = Field(default_factory=list, description="workspaces this instance serves or has loaded")
    requests: int = Field(0, description="queries answered, error replies included")
    errors: int = Field(0, description="queries answered with an ErrorReply")
    endpoints: list[str] = Field(default_factory=list, description="key expressions this instance serves")
    host: str | None = Field(None, description="the host the instance runs on, as instance ids spell it; None from an "
                             "implementation that does not say")
    pid: int | None = Field(None, ge=1, description="the instance's process id on that host, so that `lmdpgn status` "
                            "knows which process of `lmdpgn up` it is whatever its instance is named; None "
                            "from an implementation that does not say")
