"""`teleop:` section of the app config: rates, speed caps, ramp, dead zone, watchdog, lease."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

# TurtleBot3 Burger's own limits (e-Manual): no cap may exceed them.
BURGER_MAX_LINEAR_MPS = 0.22
BURGER_MAX_ANGULAR_RPS = 2.84


class TeleopConfig(BaseModel):
    """Defaults are the paper's study settings (0.05 m/s, 0.5 rad/s, ramp per tick, dead zone 0.1)."""

    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(30.0, ge=20.0, le=50.0, description="steady output rate to the link")
    max_output_hz: float = Field(
        100.0, ge=20.0, le=200.0, description="ceiling on outputs when fresh inputs are forwarded at once"
    )
    max_linear_mps: float = Field(0.05, gt=0.0, le=BURGER_MAX_LINEAR_MPS)
    max_angular_rps: float = Field(0.5, gt=0.0, le=BURGER_MAX_ANGULAR_RPS)
    ramp_linear_mps_per_tick: float = Field(0.005, gt=0.0, le=BURGER_MAX_LINEAR_MPS)
    ramp_angular_rps_per_tick: float = Field(0.05, gt=0.0, le=BURGER_MAX_ANGULAR_RPS)
    dead_zone: float = Field(0.1, ge=0.0, lt=0.9, description="joystick axis magnitude read as 0")
    watchdog_s: float = Field(0.3, gt=0.0, le=1.0, description="no fresh input for this long → zero")
    max_command_lifetime_s: float = Field(
        0.5, gt=0.0, le=2.0, description="longest `lifetime_s` a REST drive command may ask for"
    )
    lease_timeout_s: float = Field(
        3.0, gt=0.0, le=60.0, description="a lease whose holder sends nothing for this long expires"
    )

    @model_validator(mode="after")
    def _consistent(self) -> "TeleopConfig":
        if self.max_output_hz < self.rate_hz:
            raise ValueError(f"max_output_hz ({self.max_output_hz}) must be at least rate_hz ({self.rate_hz})")
        if self.lease_timeout_s < self.watchdog_s:
            raise ValueError(
                f"lease_timeout_s ({self.lease_timeout_s}) must be at least watchdog_s ({self.watchdog_s})"
            )
        return self

    @property
    def tick_s(self) -> float:
        return 1.0 / self.rate_hz
