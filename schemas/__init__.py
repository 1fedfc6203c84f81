"""Message types, the wire codec and JSON Schemas."""

from schemas.codec import (DecodeError, decode, encode, json_schema, json_schema_bytes, schema_name,
                           type_by_name)
from schemas.messages import (MESSAGE_TYPES, AttitudeEstimate, BridgeSafety, EStop, FootState, GaitEvent, GaitStatus,
                              LevelingRequest, LevelingResult, ServoCommand, ServoState, SimTruth, TerrainMap,
                              TouchdownSignals, WalkCommand)

__all__ = ["DecodeError", "decode", "encode", "json_schema", "json_schema_bytes", "schema_name", "type_by_name",
           "MESSAGE_TYPES", "AttitudeEstimate", "FootState", "GaitEvent", "GaitStatus", "LevelingRequest",
           "LevelingResult", "ServoCommand", "ServoState", "SimTruth", "TerrainMap", "TouchdownSignals", "WalkCommand", "EStop",
           "BridgeSafety"]
