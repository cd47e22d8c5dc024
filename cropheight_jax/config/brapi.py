"""What ``cropheight export`` writes into BrAPI observations and field-book CSVs."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BrAPIConfig:
    """Identifiers of the breeding database the heights go to (``[brapi]``)."""
    observation_variable_name: str = "Plant height - crop height sensor - m"
    """observationVariableName (the trait's name in the database; also the field-book trait)."""
    observation_variable_db_id: str = ""
    """observationVariableDbId of the trait in the database ("" = not sent)."""
    study_db_id: str = ""
    """studyDbId of the trial ("" = not sent)."""
    season_db_id: str = ""
    """season.seasonDbId ("" = the year of the session's date)."""
    collector: str = "cropheight_jax"
    """collector of every observation."""
