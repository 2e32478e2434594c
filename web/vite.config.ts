// Vite build of the RowPilot browser UI into web/dist (served by
// `rowpilot-gcs serve --web web/dist`). `npm run dev` proxies /api (and the
// WebSocket) to a ground station on 127.0.0.1:8080.
import { defineConfig } from "vite";

export default defineConfig({
  base: "/",
  build: { outDir: "dist", emptyOutDir: true, sourcemap: true, chunkSizeWarningLimit: 1024 },
  server: {
    proxy: { "/api": { target: "http://127.0.0.1:8080", ws: true } },
  },
});
