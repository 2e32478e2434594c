// WGS84 geodesy for the map: the plant's local NED frame (origin at the
// reference point) to latitude/longitude and back, the same ECEF maths as
// core/src/geodesy.rs; and the row shapes the map draws.

import type { GeoPoint, Row } from "./types";

const A = 6378137.0;
const F = 1 / 298.257223563;
const E2 = F * (2 - F);

function ecef(lat: number, lon: number, h: number): [number, number, number] {
  const n = A / Math.sqrt(1 - E2 * Math.sin(lat) ** 2);
  return [(n + h) * Math.cos(lat) * Math.cos(lon), (n + h) * Math.cos(lat) * Math.sin(lon), (n * (1 - E2) + h) * Math.sin(lat)];
}

function geodetic([x, y, z]: [number, number, number]): [number, number, number] {
  const p = Math.hypot(x, y);
  let lat = Math.atan2(z, p * (1 - E2));
  for (let i = 0; i < 12; i++) {
    const n = A / Math.sqrt(1 - E2 * Math.sin(lat) ** 2);
    const next = Math.atan2(z + E2 * n * Math.sin(lat), p);
    const done = Math.abs(next - lat) < 1e-15;
    lat = next;
    if (done) break;
  }
  const n = A / Math.sqrt(1 - E2 * Math.sin(lat) ** 2);
  const alt = p * Math.cos(lat) + z * Math.sin(lat) - (A * A) / n;
  return [(lat * 180) / Math.PI, (Math.atan2(y, x) * 180) / Math.PI, alt];
}

/** The local NED frame about a reference point. */
export class LocalFrame {
  private o: [number, number, number];
  private r: number[]; // ECEF -> NED, row-major 3x3

  constructor(readonly origin: GeoPoint) {
    const lat = (origin.lat_deg * Math.PI) / 180;
    const lon = (origin.lon_deg * Math.PI) / 180;
    const [sl, cl, so, co] = [Math.sin(lat), Math.cos(lat), Math.sin(lon), Math.cos(lon)];
    this.r = [-sl * co, -sl * so, cl, -so, co, 0, -cl * co, -cl * so, -sl];
    this.o = ecef(lat, lon, origin.alt_m);
  }

  /** [lat, lon] of (north, east, down) metres. */
  toLatLng(n: number, e: number, d = 0): [number, number] {
    const r = this.r;
    const x = this.o[0] + r[0] * n + r[3] * e + r[6] * d;
    const y = this.o[1] + r[1] * n + r[4] * e + r[7] * d;
    const z = this.o[2] + r[2] * n + r[5] * e + r[8] * d;
    const [la, lo] = geodetic([x, y, z]);
    return [la, lo];
  }

  /** (north, east, down) metres of a geodetic point. */
  toNed(lat_deg: number, lon_deg: number, alt_m: number): [number, number, number] {
    const p = ecef((lat_deg * Math.PI) / 180, (lon_deg * Math.PI) / 180, alt_m);
    const d = [p[0] - this.o[0], p[1] - this.o[1], p[2] - this.o[2]];
    const r = this.r;
    return [r[0] * d[0] + r[1] * d[1] + r[2] * d[2], r[3] * d[0] + r[4] * d[1] + r[5] * d[2], r[6] * d[0] + r[7] * d[1] + r[8] * d[2]];
  }
}

/** A Row's footprint as a polygon (four corners, lat/lon). */
export function rowPolygon(frame: LocalFrame, row: Row): [number, number][] {
  const [dn, de] = [row.end[0] - row.start[0], row.end[1] - row.start[1]];
  const len = Math.hypot(dn, de) || 1;
  // Unit vector to the right of start -> end, times half the width.
  const [rn, re] = [(-de / len) * (row.width_m / 2), (dn / len) * (row.width_m / 2)];
  return [
    frame.toLatLng(row.start[0] - rn, row.start[1] - re),
    frame.toLatLng(row.end[0] - rn, row.end[1] - re),
    frame.toLatLng(row.end[0] + rn, row.end[1] + re),
    frame.toLatLng(row.start[0] + rn, row.start[1] + re),
  ];
}

export function rowLength(row: Row): number {
  return Math.hypot(row.end[0] - row.start[0], row.end[1] - row.start[1]);
}

/** Heading of start -> end, degrees from North, clockwise, in [0, 360). */
export function rowHeading(row: Row): number {
  const h = (Math.atan2(row.end[1] - row.start[1], row.end[0] - row.start[0]) * 180) / Math.PI;
  return (h + 360) % 360;
}
