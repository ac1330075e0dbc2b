// Zoom and pan of the map: the wheel (about the pointer), the +/− and fit buttons, the keys
// + − 0 on the focused map, and dragging. The drawn floor is never rebuilt: only the SVG's
// viewBox changes. While the wheel turns or a drag goes on, each frame only moves and scales
// the SVG as a whole (a CSS transform: the compositor's work, no repaint of 1 000 nodes); the
// new viewBox is set once the gesture rests (COMMIT_MS). Buttons and keys set it at once. A
// drag is not a click (the map's click handler asks `wasDrag()`).
const MAX_SCALE = 40;
const DRAG_PX = 5;
const COMMIT_MS = 150;

export class MapView {
  constructor(svg) {
    this.svg = svg;
    this.base = null; // the whole map {x, y, w, h}
    this.vb = null;   // what is shown
    this.shown = null; // the viewBox attribute (this.vb once the gesture rests)
    this.timer = 0;
    this.pending = false;
    this.drag = null;
    this.dragged = false;
    this.labelScale = Infinity; // station labels show from this zoom on
    svg.addEventListener("wheel", (e) => this.onWheel(e), { passive: false });
    svg.addEventListener("pointerdown", (e) => this.onDown(e));
    svg.addEventListener("pointermove", (e) => this.onMove(e));
    svg.addEventListener("pointerup", (e) => this.onUp(e));
    svg.addEventListener("pointercancel", () => { this.drag = null; });
  }

  fit(box) {
    this.base = { ...box };
    this.vb = { ...box };
    this.commit();
  }

  get scale() { return this.base ? this.base.w / this.vb.w : 1; }

  // client (screen) px -> SVG user units for the view box `vb` (xMidYMid meet); the box is
  // the map's frame, which a gesture's transform of the SVG does not move
  metrics(vb = this.vb) {
    const r = this.svg.parentNode.getBoundingClientRect();
    const k = Math.min(r.width / vb.w, r.height / vb.h) || 1;
    return { r, k, ox: r.left + (r.width - vb.w * k) / 2, oy: r.top + (r.height - vb.h * k) / 2 };
  }

  toSvg(cx, cy) {
    const { k, ox, oy } = this.metrics();
    return [this.vb.x + (cx - ox) / k, this.vb.y + (cy - oy) / k];
  }

  zoomAt(factor, px, py, gesture = false) {
    if (!this.base) return;
    const s = Math.max(1, Math.min(MAX_SCALE, this.scale * factor));
    const f = s / this.scale;
    if (f === 1) return;
    const vb = this.vb;
    vb.x = px - (px - vb.x) / f;
    vb.y = py - (py - vb.y) / f;
    vb.w /= f; vb.h /= f;
    this.clamp();
    this.schedule(gesture);
  }

  zoomCentre(factor) {
    this.zoomAt(factor, this.vb.x + this.vb.w / 2, this.vb.y + this.vb.h / 2);
  }

  panBy(dx, dy, gesture = false) { // SVG units
    this.vb.x += dx; this.vb.y += dy;
    this.clamp();
    this.schedule(gesture);
  }

  reset() {
    if (!this.base) return;
    this.vb = { ...this.base };
    this.schedule();
  }

  clamp() {
    // the view's centre stays on the map
    const b = this.base, v = this.vb;
    const cx = Math.max(b.x, Math.min(b.x + b.w, v.x + v.w / 2));
    const cy = Math.max(b.y, Math.min(b.y + b.h, v.y + v.h / 2));
    if (v.w >= b.w) { v.x = b.x + (b.w - v.w) / 2; v.y = b.y + (b.h - v.h) / 2; return; }
    v.x = cx - v.w / 2; v.y = cy - v.h / 2;
  }

  // one update per animation frame: a gesture's as a transform, any other as the viewBox
  schedule(gesture = false) {
    this.gesture = this.gesture || gesture;
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      if (this.gesture) this.preview(); else this.commit();
      this.gesture = false;
    });
  }

  // the SVG drawn for `shown`, moved and scaled to show `vb`
  preview() {
    const c = this.shown, v = this.vb;
    const m0 = this.metrics(c), m = this.metrics(v);
    const s = m.k / m0.k;
    const ox0 = m0.ox - m0.r.left, oy0 = m0.oy - m0.r.top, ox = m.ox - m.r.left, oy = m.oy - m.r.top;
    const tx = ox - s * ox0 + (c.x - v.x) * m.k, ty = oy - s * oy0 + (c.y - v.y) * m.k;
    this.svg.style.transform = `translate(${tx.toFixed(2)}px, ${ty.toFixed(2)}px) scale(${s.toFixed(5)})`;
    this.svg.classList.add("moving");
    this.status();
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.commit(), COMMIT_MS);
  }

  commit() {
    clearTimeout(this.timer);
    const v = this.vb;
    const r = (n) => +n.toFixed(4);
    this.svg.setAttribute("viewBox", `${r(v.x)} ${r(v.y)} ${r(v.w)} ${r(v.h)}`);
    this.svg.style.transform = "";
    this.svg.classList.remove("moving");
    this.shown = { ...v };
    this.status();
  }

  status() {
    const s = this.scale;
    this.svg.dataset.zoom = s.toFixed(3);
    this.svg.classList.toggle("zoomed", s > 1.0001);
    this.svg.classList.toggle("labels", s >= this.labelScale);
  }

  onWheel(e) {
    if (!this.base || e.ctrlKey && !e.deltaY) return;
    e.preventDefault();
    const dy = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaY;
    const [px, py] = this.toSvg(e.clientX, e.clientY);
    this.zoomAt(Math.exp(-dy * 0.0025), px, py, true);
  }

  onDown(e) {
    if (e.button !== 0 || !this.base) return;
    this.drag = { id: e.pointerId, x: e.clientX, y: e.clientY, moved: false };
    this.dragged = false;
  }

  onMove(e) {
    const d = this.drag;
    if (!d || d.id !== e.pointerId) return;
    if (!d.moved) {
      if (Math.hypot(e.clientX - d.x, e.clientY - d.y) < DRAG_PX) return;
      d.moved = true;
      this.svg.classList.add("panning");
      try { this.svg.setPointerCapture(e.pointerId); } catch { /* synthetic pointer */ }
    }
    const { k } = this.metrics();
    this.panBy(-(e.clientX - d.x) / k, -(e.clientY - d.y) / k, true);
    d.x = e.clientX; d.y = e.clientY;
  }

  onUp(e) {
    const d = this.drag;
    if (!d || d.id !== e.pointerId) return;
    this.drag = null;
    if (d.moved) {
      this.dragged = true; // the click that follows is the end of a drag
      this.svg.classList.remove("panning");
      setTimeout(() => { this.dragged = false; }, 0);
    }
  }

  wasDrag() { return this.dragged; }

  onKey(e) {
    if (e.key === "+" || e.key === "=") this.zoomCentre(1.5);
    else if (e.key === "-" || e.key === "_") this.zoomCentre(1 / 1.5);
    else if (e.key === "0") this.reset();
    else return false;
    return true;
  }
}
