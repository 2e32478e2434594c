// The ground station's HTTP API (docs/gcs.md), typed. Every call goes to
// the same origin; the session cookie set by POST /api/login carries the
// caller. A failure is an ApiError with the server's message and field.

import type {
  CommandKind, CommandSent, Done, FlightReport, FlightRow, ImportedPlant, ItemList, LoggedIn, Me, MissionRows,
  MissionSent, MissionSummary, PlanPreview, PlanRequest, PlantSummary, PlantVersion, PlantVersionSummary,
  ProposalRow, RegularPlant, RowEdit, StoredMission, TrackPoint, VehicleRow, LinkStats, Decided, ProposalRows,
} from "./types";

export class ApiError extends Error {
  constructor(
    readonly status: number,
    message: string,
    readonly field?: string,
  ) {
    super(message);
  }
}

/** Called on any 401 (session expired or logged out elsewhere). */
let onUnauthorized: () => void = () => {};
export function setUnauthorizedHandler(f: () => void): void {
  onUnauthorized = f;
}

async function request<T>(method: string, path: string, body?: unknown, contentType?: string): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json" };
  let payload: BodyInit | undefined;
  if (body !== undefined) {
    if (typeof body === "string") {
      payload = body;
      headers["Content-Type"] = contentType ?? "text/plain";
    } else {
      payload = JSON.stringify(body);
      headers["Content-Type"] = "application/json";
    }
  }
  let resp: Response;
  try {
    resp = await fetch(path, { method, headers, body: payload, credentials: "same-origin" });
  } catch (e) {
    throw new ApiError(0, `the ground station did not answer (${(e as Error).message})`);
  }
  const text = await resp.text();
  let json: unknown = null;
  if (text) {
    try {
      json = JSON.parse(text);
    } catch {
      json = null;
    }
  }
  if (!resp.ok) {
    const err = (json ?? {}) as { error?: string; field?: string };
    if (resp.status === 401 && path !== "/api/login") onUnauthorized();
    throw new ApiError(resp.status, err.error ?? `${resp.status} ${resp.statusText}`, err.field);
  }
  return json as T;
}

const get = <T>(p: string) => request<T>("GET", p);
const post = <T>(p: string, b?: unknown, ct?: string) => request<T>("POST", p, b ?? {}, ct);

export const api = {
  login: (user: string, password: string) =>
    request<LoggedIn>("POST", "/api/login", { user, password }),
  logout: () => post<Done>("/api/logout"),
  me: () => get<Me>("/api/me"),

  plants: () => get<PlantSummary[]>("/api/plants"),
  plant: (id: number) => get<PlantVersion>(`/api/plants/${id}`),
  plantVersions: (id: number) => get<PlantVersionSummary[]>(`/api/plants/${id}/versions`),
  plantVersion: (id: number, version: number) => get<PlantVersion>(`/api/plants/${id}/versions/${version}`),
  createPlant: (p: RegularPlant) => post<PlantVersion>("/api/plants", p),
  importPlant: (text: string, contentType: string, query: Record<string, string>) => {
    const q = new URLSearchParams(Object.entries(query).filter(([, v]) => v !== "")).toString();
    return post<ImportedPlant>(`/api/plants/import${q ? "?" + q : ""}`, text, contentType);
  },
  editRow: (plantId: number, rowId: string, edit: RowEdit) =>
    request<PlantVersion>("PUT", `/api/plants/${plantId}/rows/${encodeURIComponent(rowId)}`, edit),

  plan: (r: PlanRequest) => post<PlanPreview>("/api/plan", r),
  createMission: (r: PlanRequest) => post<StoredMission>("/api/missions", r),
  missions: () => get<MissionSummary[]>("/api/missions"),
  mission: (id: number) => get<StoredMission>(`/api/missions/${id}`),
  missionRows: (id: number) => get<MissionRows>(`/api/missions/${id}/rows`),
  exportUrl: (id: number, format: "plan" | "kml" | "geojson" | "waypoints", sortie = 1) =>
    `/api/missions/${id}/${format}?sortie=${sortie}`,

  vehicles: () => get<VehicleRow[]>("/api/vehicles"),
  links: () => get<LinkStats[]>("/api/vehicles/links"),
  sendMission: (vehicle: string, mission_id: number, sortie: number) =>
    post<MissionSent>(`/api/vehicles/${encodeURIComponent(vehicle)}/mission`, { mission_id, sortie }),
  command: (vehicle: string, command: CommandKind) =>
    post<CommandSent>(`/api/vehicles/${encodeURIComponent(vehicle)}/command`, { command }),

  flights: () => get<FlightRow[]>("/api/flights"),
  track: (id: number) => get<TrackPoint[]>(`/api/flights/${id}/track`),
  report: (id: number) => get<FlightReport>(`/api/flights/${id}/report`),

  proposals: (status?: "pending" | "approved" | "rejected") =>
    get<ProposalRow[]>(`/api/proposals${status ? "?status=" + status : ""}`),
  proposal: (id: number) => get<ProposalRow>(`/api/proposals/${id}`),
  proposalRows: (id: number) => get<ProposalRows>(`/api/proposals/${id}/rows`),
  decide: (id: number, approved: boolean, comment: string) =>
    post<Decided>(`/api/proposals/${id}/decision`, { approved, comment }),
};

/** The rows and reference point a stored mission was planned on (the
 * server's answer: the plant version when it has it, else the rows the
 * mission flies); null for a mission imported from a file. */
export async function rowsOfMission(m: StoredMission): Promise<MissionRows | null> {
  try {
    return await api.missionRows(m.id);
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) return null;
    throw e;
  }
}

/** Positions (lat, lon) of a mission's items, in order (items without a position skipped). */
export function itemPath(list: ItemList): [number, number][] {
  const out: [number, number][] = [];
  for (const it of list.items) {
    const lat = it.params[4];
    const lon = it.params[5];
    if (lat !== null && lon !== null && Number.isFinite(lat) && Number.isFinite(lon) && !(lat === 0 && lon === 0)) {
      out.push([lat, lon]);
    }
  }
  return out;
}
