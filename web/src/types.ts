// The ground station's JSON shapes as the browser sees them: the store's
// rows (plants, missions, flights, proposals) and core's wire payloads
// (Telemetry, DetectionMsg, OverlayMeta, Progress, Proposal, Event), as
// serialised by gcs-server (docs/gcs.md, core/src/protocol.rs).

export type Role = "viewer" | "operator" | "admin";

export interface Me {
  user: string;
  role: Role;
}

export interface GeoPoint {
  lat_deg: number;
  lon_deg: number;
  alt_m: number;
}

/** A PV row: centre line (north, east) metres about the plant's reference point. */
export interface Row {
  id: string;
  start: [number, number];
  end: [number, number];
  width_m: number;
  panel_height_m: number;
}

export interface PlantSummary {
  id: number;
  name: string;
  created_at: number;
  latest_version: number;
  rows: number;
}

export interface PlantVersion {
  id: number;
  plant_id: number;
  version: number;
  note: string;
  created_by: string;
  created_at: number;
  origin: GeoPoint;
  rows: Row[];
}

export interface PlantVersionSummary {
  id: number;
  version: number;
  note: string;
  created_by: string;
  created_at: number;
  rows: number;
}

export interface RegularPlant {
  name: string;
  origin: GeoPoint;
  heading_deg: number;
  rows: number;
  length_m: number;
  pitch_m: number;
  width_m: number;
  panel_height_m: number;
}

export interface RowEdit {
  start?: [number, number];
  end?: [number, number];
  width_m?: number;
  panel_height_m?: number;
  delete?: boolean;
  note?: string;
}

export type Corner = "nearest_home" | "north_west" | "north_east" | "south_west" | "south_east";
export type EndAction = "rtl" | "land";

export interface PlanParams {
  camera: { sensor_width_mm: number; focal_mm: number; width_px: number; height_px: number };
  gsd_cm?: number;
  height_m?: number;
  margin_m?: number;
  speed_m_s?: number;
  run_in_m?: number;
  run_out_m?: number;
  transit_height_m?: number;
  end_action?: EndAction;
  order?: { kind: "serpentine"; start_corner: Corner };
  battery?: { flight_time_s: number; reserve_fraction?: number };
}

export interface MissionItem {
  command: number;
  frame: number;
  params: (number | null)[];
  auto_continue: boolean;
}

export interface ItemList {
  home: [number, number, number];
  items: MissionItem[];
}

export interface MissionRow {
  row: Row;
  reverse: boolean;
}

/** core's Mission: what the agent flies. */
export interface Mission {
  id: string;
  origin: GeoPoint;
  rows: MissionRow[];
  height_m: number;
  speed_m_s: number;
  run_in_m: number;
  run_out_m: number;
  transit_height_m: number | null;
  end_action: EndAction;
}

export interface PlanStats {
  height_m: number;
  gsd_cm: number;
  footprint_across_m: number;
  footprint_along_m: number;
  speed_m_s: number;
  speed_cap_m_s: number | null;
  transit_height_m: number;
  rows: number;
  length_m: number;
  flight_time_s: number;
  sorties: number;
  rows_per_sortie: number[];
}

export interface Sortie {
  mission: Mission;
  items: ItemList;
  stats: { rows: number; row_ids: string[]; length_m: number; flight_time_s: number };
}

export interface Plan {
  stats: PlanStats;
  sorties: Sortie[];
  notes: string[];
}

export interface MissionSummary {
  id: number;
  name: string;
  source: string;
  plant_version_id: number | null;
  created_by: string;
  created_at: number;
}

export interface StoredMission extends MissionSummary {
  params: PlanParams | null;
  plan: { kind: "planned"; plan: Plan } | { kind: "imported"; items: ItemList };
}

export interface VehicleRow {
  id: string;
  first_seen: number;
  last_seen: number;
  alive: boolean;
}

export interface FlightRow {
  id: number;
  vehicle_id: string;
  mission_id: number | null;
  started_at: number;
  ended_at: number | null;
  state: string;
}

export interface TrackPoint {
  time_s: number;
  lat_deg: number | null;
  lon_deg: number | null;
  alt_m: number | null;
  ned: [number, number, number];
  row_id: string | null;
  cross_track_m: number | null;
  line_lost: boolean;
}

export interface FlightReport {
  flight_id: number;
  rows: { row_id: string; cross_track: [number, number][]; cross_track_rms_m: number | null; line_lost_s: number }[];
  corrections: { time_s: number; message: string; ref_id: string | null }[];
  line_lost_s: number;
  /** Every event of the flight (present when the server sends it). */
  events?: { time_s: number; kind: string; message: string; ref_id: string | null }[];
}

/** A plant-level map correction estimated by the agent. */
export interface Proposal {
  v: number;
  id: string;
  time_s: number;
  mission_id: string;
  north_m: number;
  east_m: number;
  rotation_deg: number;
  sigma_north_m: number;
  sigma_east_m: number;
  sigma_rotation_deg: number;
  rows_used: number;
  magnitude_m: number;
  needs_approval: boolean;
}

export interface DecisionRow {
  id: number;
  proposal: number;
  approved: boolean;
  comment: string;
  operator: string;
  decided_at: number;
  published_at: number | null;
  acknowledged_at: number | null;
  corrected_plant_version: number | null;
}

export interface ProposalRow {
  id: number;
  vehicle_id: string;
  proposal_id: string;
  mission_id: string;
  flight_id: number | null;
  proposal: Proposal;
  status: "pending" | "approved" | "rejected";
  received_at: number;
  decision: DecisionRow | null;
}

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
