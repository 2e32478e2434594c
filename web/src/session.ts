// Who is logged in (GET /api/me, POST /api/login) and what they may do:
// operators (and admins) write, plan, send and decide; viewers only look.
// Controls that need the operator role carry the class `op-only` and are
// hidden for a viewer by `applyRole`.

import { api } from "./api";
import type { Me } from "./types";

let current: Me | null = null;

export function me(): Me | null {
  return current;
}

export function canOperate(): boolean {
  return current?.role === "operator" || current?.role === "admin";
}

export function setMe(m: Me | null): void {
  current = m;
  document.body.dataset.role = m?.role ?? "";
}

/** Hides operator-only controls inside `root` for a viewer. */
export function applyRole(root: ParentNode): void {
  const op = canOperate();
  root.querySelectorAll<HTMLElement>(".op-only").forEach((e) => {
    e.hidden = !op;
  });
}

const MARK = "rowpilot.logged-in";

/** The current user, asked of the server only when this browser logged in
 * before (so that a first visit shows the login form without a 401). */
export async function restore(): Promise<Me | null> {
  if (!localStorage.getItem(MARK)) return null;
  try {
    const m = await api.me();
    setMe(m);
    return m;
  } catch {
    localStorage.removeItem(MARK);
    return null;
  }
}

export async function login(user: string, password: string): Promise<Me> {
  const r = await api.login(user, password);
  localStorage.setItem(MARK, "1");
  const m = { user: r.user, role: r.role };
  setMe(m);
  return m;
}

export async function logout(): Promise<void> {
  localStorage.removeItem(MARK);
  try {
    await api.logout();
  } finally {
    setMe(null);
  }
}

export function forget(): void {
  localStorage.removeItem(MARK);
  setMe(null);
}
