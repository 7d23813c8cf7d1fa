// The API docs page (/docs): Swagger UI from the pinned npm package `swagger-ui-dist`, bundled by
// esbuild into web/docs/dist/ (make setup), so the page loads nothing from a CDN and runs
// no inline script (its Content-Security-Policy allows scripts of this origin only).
import SwaggerUIBundle from "swagger-ui-dist/swagger-ui-bundle.js";
import "swagger-ui-dist/swagger-ui.css";

window.ui = SwaggerUIBundle({
  url: "/openapi.json",
  dom_id: "#swagger-ui",
  layout: "BaseLayout",
  deepLinking: true,
  showExtensions: true,
  showCommonExtensions: true,
  presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset].filter(Boolean),
});
