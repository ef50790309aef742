"""`[track]`: associating detections across frames and confirming a person."""

from __future__ import annotations

from pydantic import Field, model_validator

from sard.config.base import Section


class TrackConfig(Section):
    """Confirmation after N hits in M frames with a median-score threshold (against flukes)."""

    iou_min: float = Field(0.2, ge=0, le=1, description="Minimum IoU to associate in the image.")
    gate_m: float = Field(
        8.0, gt=0, le=1000, description="Maximum ground distance to associate (m)."
    )
    confirm_hits: int = Field(3, ge=1, le=100, description="Hits needed to confirm (N of M).")
    confirm_window: int = Field(5, ge=1, le=100, description="Frames considered (M).")
    min_median_score: float = Field(
        0.3,
        ge=0,
        le=1,
        description="Median detection score needed to confirm; a track with the hits but "
        "not the score is held: logged once (`track_held`) and counted, not reported.",
    )
    drop_after_s: float = Field(10.0, gt=0, le=3600, description="Forget a track unseen this long.")

    @model_validator(mode="after")
    def _n_of_m(self) -> TrackConfig:
        if self.confirm_hits > self.confirm_window:
            raise ValueError("confirm_hits must be <= confirm_window")
        return self
