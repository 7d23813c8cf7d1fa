// For the browser tests only: IWER (Meta's WebXR emulator) as a global, injected before the page.
import { XRDevice, metaQuest3 } from "iwer";

window.IWER = { XRDevice, metaQuest3 };
