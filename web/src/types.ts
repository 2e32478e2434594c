// The ground station's JSON shapes as the browser sees them, all generated
// from its OpenAPI document (api.gen.ts), which derives them from the
// server's Rust types: the HTTP API's answers and the live socket's
// messages (core's wire payloads as gcs-server relays them; docs/gcs.md,
// core/src/protocol.rs).

import type { components } from "./api.gen";

/** The API's schemas, generated from its OpenAPI document (api.gen.ts). */
type Schemas = components["schemas"];

export type Role = Schemas["Role"];
export type Me = Schemas["Me"];
export type GeoPoint = Schemas["GeoPoint"];
export type Row = Schemas["Row"];
/** A row with its footprint (WGS84), length and heading, as the server computes them. */
export type RowOnMap = Schemas["RowOnMap"];
export type PlantSummary = Schemas["PlantSummary"];
export type PlantVersion = Schemas["PlantVersion"];
export type PlantVersionSummary = Schemas["VersionSummary"];
export type ImportedPlant = Schemas["ImportedPlant"];
export type RegularPlant = Schemas["RegularParams"];
export type RowEdit = Schemas["RowEdit"];
export type Corner = Schemas["Corner"];
export type EndAction = Schemas["EndAction"];
/** Planning parameters as sent (a field left out takes its default). */
export type PlanParams = Schemas["PlanParamsInput"];
export type MissionItem = Schemas["MissionItem"];
export type ItemList = Schemas["ItemList"];
export type MissionRow = Schemas["MissionRow"];
export type Mission = Schemas["Mission"];
export type PlanStats = Schemas["PlanStats"];
export type Sortie = Schemas["Sortie"];
export type Plan = Schemas["Plan"];
export type PlanPreview = Schemas["PlanPreview"];
export type MissionSummary = Schemas["MissionSummary"];
export type StoredMission = Schemas["StoredMission"];
export type MissionRows = Schemas["MissionRows"];
export type VehicleRow = Schemas["VehicleRow"];
export type LinkStats = Schemas["LinkStats"];
export type FlightRow = Schemas["FlightRow"];
export type TrackPoint = Schemas["TrackPoint"];
export type FlightReport = Schemas["FlightReport"];
export type Proposal = Schemas["Proposal"];
export type DecisionRow = Schemas["DecisionRow"];
export type Decided = Schemas["Decided"];
export type ProposalRow = Schemas["ProposalRow"];
export type ProposalRows = Schemas["ProposalRows"];
export type MissionSent = Schemas["MissionSent"];
export type CommandSent = Schemas["CommandSent"];
export type LoggedIn = Schemas["LoggedIn"];
export type Done = Schemas["Done"];
export type PlanRequest = Schemas["PlanRequest"];
export type CommandKind = Schemas["CommandKind"];
export type ImagerySummary = Schemas["ImagerySummary"];
export type Orthophoto = Schemas["Orthophoto"];
export type CacheJob = Schemas["CacheJob"];
export type OrthophotoDeleted = Schemas["Deleted"];

// The live socket's messages (GET /api/ws): its text messages are JSON of
// LiveMessage, each carrying one of core's wire payloads as the agent sent
// it; its binary ones an overlay frame's FrameHead, then the JPEG.

export type MissionState = Schemas["MissionState"];
export type LinkHealth = Schemas["LinkHealth"];
export type CompensatorState = Schemas["CompensatorState"];
export type Telemetry = Schemas["Telemetry"];
export type ImageLine = Schemas["ImageLine"];
export type DetectionMsg = Schemas["DetectionMsg"];
export type OverlayMeta = Schemas["OverlayMeta"];
export type Progress = Schemas["Progress"];
/** An agent's event (named apart from the DOM's Event). */
export type AgentEvent = Schemas["Event"];
export type EventKind = Schemas["EventKind"];
/** JSON text messages of GET /api/ws. */
export type LiveMessage = Schemas["LiveMessage"];
/** The JSON head of a binary message of GET /api/ws. */
export type FrameHead = Schemas["FrameHead"];

/** A binary message of GET /api/ws, split: its head and the JPEG after it. */
export interface OverlayFrame extends FrameHead {
  jpeg: Uint8Array;
}
