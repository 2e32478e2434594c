// What the Fly page says of a vehicle's mission and of the row it follows:
// one derivation from the vehicle's latest messages, read by the vehicle
// panel, the camera panel and the plots alike, so that they cannot
// disagree. The mission state is the newer of the telemetry's and the
// progress report's (both carry it, at different rates); the line is
// followed only on a row, and there the agent's `line_lost` (debounced over
// frames) says whether it is tracked. A single frame without a row is a
// fact of that frame, shown on it, not a change of the line's state.

import type { MissionState, Progress, Telemetry } from "./types";

export type LineKind = "no_telemetry" | "not_on_row" | "tracked" | "lost";

export interface VehicleState {
  /** The mission state, `null` before any telemetry or progress. */
  state: MissionState | null;
  row: string | null;
  line: LineKind;
  /** What every panel prints for the line. */
  lineLabel: string;
}

const LINE_LABEL: Record<LineKind, string> = {
  no_telemetry: "no telemetry yet",
  not_on_row: "not following a row",
  tracked: "tracked",
  lost: "LOST",
};

/** The vehicle's state from its latest telemetry and progress report. */
export function vehicleState(t: Telemetry | null, p: Progress | null): VehicleState {
  const newer = p && (!t || p.time_s >= t.time_s) ? p : t;
  const state = newer?.state ?? null;
  const row = state === "on_row" ? (newer?.row_id ?? t?.row_id ?? p?.row_id ?? null) : null;
  let line: LineKind;
  if (!t) line = "no_telemetry";
  else if (state !== "on_row") line = "not_on_row";
  else line = t.line_lost ? "lost" : "tracked";
  return { state, row, line, lineLabel: LINE_LABEL[line] };
}

/** The cross-track a plot shows for telemetry `t`: only on a row. */
export function plottedCrossTrack(t: Telemetry): number | null {
  return t.state === "on_row" ? t.cross_track_m : null;
}
