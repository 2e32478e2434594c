// The ground station's JSON shapes as the browser sees them: the HTTP
// API's answers, generated from its OpenAPI document, and core's wire
// payloads on the live socket (Telemetry, DetectionMsg, OverlayMeta,
// Progress, Event), as serialised by gcs-server (docs/gcs.md,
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

// The live socket's messages (core's wire payloads, as the station relays
// them): not HTTP answers, so not in the OpenAPI document.

export type MissionState =
  | "idle" | "ready" | "arming" | "taking_off" | "transit" | "on_row"
  | "paused" | "suspended" | "returning" | "landing" | "done";

export interface Telemetry {
  v: number;
  time_s: number;
  position_ned: [number, number, number];
  velocity_ned: [number, number, number];
  lat_deg: number | null;
  lon_deg: number | null;
  alt_m: number | null;
  attitude_deg: [number, number, number];
  mode: string;
  armed: boolean;
  battery_pct: number | null;
  battery_v: number | null;
  gnss_fix: number | null;
  satellites: number | null;
  link: { autopilot: boolean; heartbeat_age_s: number; camera: boolean };
  state: MissionState;
  row_index: number | null;
  row_id: string | null;
  cross_track_m: number | null;
  heading_error_deg: number | null;
  correction_m: number;
  compensator: { p_m: number; i_m: number; saturated: boolean; frozen: boolean };
  line_lost: boolean;
}

export interface ImageLine {
  x0: number;
  y0: number;
  x1: number;
  y1: number;
}

export interface DetectionMsg {
  v: number;
  time_s: number;
  seq: number;
  width: number;
  height: number;
  found: boolean;
  x_px: number | null;
  angle_deg: number | null;
  confidence: number;
  edges: ImageLine[];
  rows_seen: number;
  latency_ms: number;
  offset_m: number | null;
}

export interface OverlayMeta {
  v: number;
  time_s: number;
  seq: number;
  width: number;
  height: number;
  /** JPEG pixels -> detection (full-frame) pixels. */
  scale: number;
  detection: DetectionMsg;
}

export interface Progress {
  v: number;
  time_s: number;
  mission_id: string | null;
  state: MissionState;
  row_index: number | null;
  row_id: string | null;
  rows_total: number;
  rows_done: number;
  along_m: number | null;
}

export interface AgentEvent {
  v: number;
  time_s: number;
  kind: string;
  message: string;
  ref_id: string | null;
}

/** JSON text messages of GET /api/ws. */
export type LiveMessage =
  | { type: "telemetry"; vehicle: string; data: Telemetry }
  | { type: "detection"; vehicle: string; data: DetectionMsg }
  | { type: "progress"; vehicle: string; data: Progress }
  | { type: "event"; vehicle: string; data: AgentEvent }
  | { type: "proposal"; vehicle: string; id: number; data: Proposal }
  | { type: "vehicle"; vehicle: string; alive: boolean };

/** A binary message of GET /api/ws: an overlay frame. */
export interface OverlayFrame {
  vehicle: string;
  meta: OverlayMeta;
  jpeg: Uint8Array;
}
