/* reuse_torch report viewer: side-by-side image panels with synchronised zoom and pan, flipping, exposure,
 * false-colour maps with colour bars, a crop inspector, the sortable results table and the provenance.
 *
 * Data: window.REUSE_PAGE (page/data.js: the page document, reuse_torch/report_page/model.py) and
 * window.REUSE_PAGE_BLOBS (page/panel-<k>.js: per panel and view, float32 data encoded as in
 * reuse_torch/report_page/codec.py: byte planes, zlib, base64). No fetch, no modules, no network:
 * the page works from file://.
 *
 * Display (the same formulas as reuse_torch/io/preview.py and report_page/maps.py):
 *   RGB views:    v = clamp(x * 2^EV, 0, 1); byte = floor(255 * srgb(v) + 1/2)
 *   scalar views: t = (f(x) - f(vmin)) / (f(vmax) - f(vmin)) clamped, f = log10 or identity;
 *                 colour = colormap[floor(255 t + 1/2)]
 * State for tests and scripts: window.viewerState (mode, active, view, exposure, zoom, cx, cy, pixelScale, crop,
 * cropStats); window.reuseViewer has imageToClient / clientToImage (panel i's canvas <-> image pixels) and data(id, view).
 * MIT licence, part of reuse_torch.
 */
(function () {
  "use strict";
  var D = window.REUSE_PAGE;
  var BLOBS = window.REUSE_PAGE_BLOBS || {};
  var app = document.getElementById("app");
  var W, H, NP;
  var S = window.viewerState = {
    ready: false, error: null, mode: "grid", active: 0, view: "image", lastMap: null, exposure: 0,
    zoom: 1, cx: 0, cy: 0, crop: null, cropStats: [], hover: null, panels: [], views: [], sort: null,
  };
  var data = {};      // panel id -> view key -> Float32Array
  var cache = {};     // panel id + "|" + view -> {canvas, exposure}
  var figs = [];      // per panel: {fig, canvas, readout}
  var viewByKey = {};
  var luts = {};
  var el = {};
  var MAX_PIXEL_SCALE = 64;  // screen pixels per image pixel at the deepest zoom

  // ------------------------------------------------------------------ small DOM helpers
  function h(tag, attrs, children) {
    var e = document.createElement(tag);
    if (attrs) Object.keys(attrs).forEach(function (k) {
      if (k === "text") e.textContent = attrs[k];
      else if (k === "class") e.className = attrs[k];
      else if (k.slice(0, 2) === "on") e.addEventListener(k.slice(2), attrs[k]);
      else e.setAttribute(k, attrs[k]);
    });
    (children || []).forEach(function (c) { if (c != null) e.appendChild(typeof c === "string" ? document.createTextNode(c) : c); });
    return e;
  }
  function fmt(v, digits) {
    if (v == null || !isFinite(v)) return "–";
    if (v === 0) return "0";
    var a = Math.abs(v);
    return (a >= 1e-3 && a < 1e5) ? String(+v.toPrecision(digits || 4)) : v.toExponential((digits || 4) - 1);
  }
  function fail(message) {
    S.error = message;
    app.dataset.state = "error";
    var b = h("p", {"class": "banner error", text: "The page could not be built: " + message});
    app.insertBefore(b, app.firstChild);
    console.error("reuse_torch report: " + message);
  }

  // ------------------------------------------------------------------ decoding (codec.py in reverse)
  function base64Bytes(text) {
    var bin = atob(text), n = bin.length, out = new Uint8Array(n);
    for (var i = 0; i < n; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  var LITTLE_ENDIAN = new Uint8Array(new Uint32Array([1]).buffer)[0] === 1;
  function decodeFloat32(blob) {
    var n = blob.shape.reduce(function (a, b) { return a * b; }, 1);
    var stream = new Blob([base64Bytes(blob.data)]).stream().pipeThrough(new DecompressionStream("deflate"));
    return new Response(stream).arrayBuffer().then(function (buf) {
      var planes = new Uint8Array(buf);
      if (planes.length !== 4 * n) throw new Error("expected " + 4 * n + " bytes, got " + planes.length);
      var bytes = new Uint8Array(4 * n);
      for (var b = 0; b < 4; b++) {
        var off = b * n, dst = LITTLE_ENDIAN ? b : 3 - b;
        for (var i = 0; i < n; i++) bytes[4 * i + dst] = planes[off + i];
      }
      return new Float32Array(bytes.buffer);
    });
  }
  function decodeAll() {
    var jobs = [];
    D.panels.forEach(function (p) {
      var blobs = BLOBS[p.id];
      if (!blobs) throw new Error("no data for panel " + p.label + " (page/panel-*.js missing?)");
      data[p.id] = {};
      p.views.forEach(function (key) {
        var b = blobs[key];
        if (!b) throw new Error("panel " + p.label + ": no data for view " + key);
        var want = viewByKey[key].kind === "rgb" ? [H, W, 3] : [H, W];
        if (b.shape.join("x") !== want.join("x")) throw new Error("panel " + p.label + ": view " + key + " is " + b.shape.join("x"));
        jobs.push(decodeFloat32(b).then(function (a) { data[p.id][key] = a; }));
      });
    });
    return Promise.all(jobs);
  }

  // ------------------------------------------------------------------ pixels of a view
  function srgb(x) { return x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055; }
  function lut(name) {
    if (!luts[name]) {
      var hex = D.colormaps[name], t = new Uint8Array(768);
      for (var i = 0; i < 768; i++) t[i] = parseInt(hex.substr(2 * i, 2), 16);
      luts[name] = t;
    }
    return luts[name];
  }
  function colourIndex(v, spec) {
    var t;
    if (spec.scale === "log") {
      var lo = Math.log10(spec.vmin), hi = Math.log10(spec.vmax);
      t = ((v > 0 ? Math.log10(v) : lo) - lo) / (hi - lo);
    } else {
      t = (v - spec.vmin) / (spec.vmax - spec.vmin);
    }
    t = t < 0 ? 0 : t > 1 ? 1 : (t === t ? t : 0);
    return Math.floor(255 * t + 0.5);
  }
  function viewCanvas(p, key) {
    var a = data[p.id][key];
    if (!a) return null;
    var spec = viewByKey[key], id = p.id + "|" + key;
    var c = cache[id];
    if (c && (spec.kind !== "rgb" || c.exposure === S.exposure)) return c.canvas;
    var canvas = c ? c.canvas : h("canvas", {width: W, height: H});
    var ctx = canvas.getContext("2d"), img = ctx.createImageData(W, H), px = img.data, n = W * H, i;
    if (spec.kind === "rgb") {
      var gain = Math.pow(2, S.exposure);
      for (i = 0; i < n; i++) {
        for (var ch = 0; ch < 3; ch++) {
          var v = a[3 * i + ch] * gain;
          v = v < 0 ? 0 : v > 1 ? 1 : v;
          px[4 * i + ch] = Math.floor(255 * srgb(v) + 0.5);
        }
        px[4 * i + 3] = 255;
      }
    } else {
      var table = lut(spec.colormap);
      for (i = 0; i < n; i++) {
        var k = 3 * colourIndex(a[i], spec);
        px[4 * i] = table[k]; px[4 * i + 1] = table[k + 1]; px[4 * i + 2] = table[k + 2]; px[4 * i + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    cache[id] = {canvas: canvas, exposure: S.exposure};
    return canvas;
  }

  // ------------------------------------------------------------------ geometry: one view transform for all panels
  function fitScale(c) { return Math.min(c.width / W, c.height / H); }
  function pixelScale(c) { return fitScale(c) * S.zoom; }
  function maxZoom(c) { return Math.max(1, MAX_PIXEL_SCALE * (window.devicePixelRatio || 1) / fitScale(c)); }
  function canvasPoint(e, c) {
    var r = c.getBoundingClientRect();
    return {x: (e.clientX - r.left) * c.width / r.width, y: (e.clientY - r.top) * c.height / r.height};
  }
  function toImage(c, p) {
    var s = pixelScale(c);
    return {x: S.cx + (p.x - c.width / 2) / s, y: S.cy + (p.y - c.height / 2) / s};
  }
  function resetView() { S.zoom = 1; S.cx = W / 2; S.cy = H / 2; }
  /** Client (CSS, viewport) and canvas coordinates of image point (x, y) (pixel k spans [k, k + 1)) in panel i. */
  function imageToClient(i, x, y) {
    var c = figs[i].canvas, r = c.getBoundingClientRect(), s = pixelScale(c);
    var px = c.width / 2 + (x - S.cx) * s, py = c.height / 2 + (y - S.cy) * s;
    return {x: r.left + px * r.width / c.width, y: r.top + py * r.height / c.height,
            canvasX: Math.floor(px), canvasY: Math.floor(py)};
  }

  /** Image coordinates (continuous) under client point (x, y) of panel i's canvas. */
  function clientToImage(i, x, y) {
    var c = figs[i].canvas, r = c.getBoundingClientRect();
    return toImage(c, {x: (x - r.left) * c.width / r.width, y: (y - r.top) * c.height / r.height});
  }

  // ------------------------------------------------------------------ drawing
  function drawPanel(i) {
    var f = figs[i], c = f.canvas, ctx = c.getContext("2d"), p = D.panels[i];
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#202022";
    ctx.fillRect(0, 0, c.width, c.height);
    var src = viewCanvas(p, S.view);
    if (!src) {
      ctx.fillStyle = "#9a9a9a";
      ctx.font = (12 * (window.devicePixelRatio || 1)) + "px system-ui, sans-serif";
      ctx.textAlign = "center";
      ctx.fillText("no " + viewByKey[S.view].title + " view for " + (p.role === "reference" ? "the reference" : "this panel"),
                   c.width / 2, c.height / 2);
      return;
    }
    var s = pixelScale(c);
    ctx.imageSmoothingEnabled = false;
    ctx.setTransform(s, 0, 0, s, c.width / 2 - S.cx * s, c.height / 2 - S.cy * s);
    ctx.drawImage(src, 0, 0);
    if (S.crop) {
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      var x0 = c.width / 2 + (S.crop.x0 - S.cx) * s, y0 = c.height / 2 + (S.crop.y0 - S.cy) * s;
      ctx.strokeStyle = "#38bdf8";
      ctx.lineWidth = 2 * (window.devicePixelRatio || 1);
      ctx.strokeRect(x0, y0, (S.crop.x1 - S.crop.x0) * s, (S.crop.y1 - S.crop.y0) * s);
    }
  }
  function drawAll() {
    for (var i = 0; i < NP; i++) if (!figs[i].fig.hidden) drawPanel(i);
    S.pixelScale = pixelScale(figs[S.mode === "single" ? S.active : 0].canvas) / (window.devicePixelRatio || 1);
    el.zoomOut.textContent = "zoom " + fmt(S.zoom, 3) + "x (" + fmt(S.pixelScale, 3) + " screen px per pixel)";
    app.dataset.view = S.view; app.dataset.mode = S.mode; app.dataset.active = String(S.active);
    app.dataset.exposure = String(S.exposure);
  }
  function layout() {
    var dpr = window.devicePixelRatio || 1;
    var avail = Math.max(240, el.panels.clientWidth || app.clientWidth - 40);
    var cw, gap = 12 + 14;  // flex gap + figure padding and border
    if (S.mode === "single") {
      cw = Math.min(avail - gap, 1100);
    } else {
      var per = Math.max(1, Math.min(NP, Math.floor((avail + 12) / (240 + gap))));
      cw = Math.min(420, Math.floor((avail + 12) / per) - gap);
    }
    var ch = Math.round(cw * H / W);
    var maxH = S.mode === "single" ? Math.max(300, window.innerHeight * 0.72) : 420;
    if (ch > maxH) { ch = Math.round(maxH); cw = Math.round(ch * W / H); }
    figs.forEach(function (f, i) {
      f.fig.hidden = S.mode === "single" && i !== S.active;
      f.fig.classList.toggle("active", S.mode === "single" || i === S.active);
      f.canvas.style.width = cw + "px"; f.canvas.style.height = ch + "px";
      f.canvas.width = Math.round(cw * dpr); f.canvas.height = Math.round(ch * dpr);
      f.fig.style.width = (cw + 14) + "px";
    });
    Array.prototype.forEach.call(el.tabs.children, function (b, i) { b.classList.toggle("on", i === S.active); });
    el.tabs.hidden = S.mode !== "single";
    el.layoutBtn.textContent = S.mode === "single" ? "show all panels (g)" : "flip one panel (g)";
  }
  function update(opts) {
    if (opts && opts.layout) layout();
    Array.prototype.forEach.call(el.viewBtns, function (b) { b.classList.toggle("on", b.dataset.view === S.view); });
    el.expRange.value = S.exposure;
    el.expOut.textContent = (S.exposure >= 0 ? "+" : "") + S.exposure.toFixed(1) + " EV";
    drawAll();
    drawColorbar();
    if (opts && opts.crop) renderCrops();
    readout();
  }

  // ------------------------------------------------------------------ colour bar
  function ticks(spec) {
    var out = [];
    if (spec.scale === "log") {
      var lo = Math.log10(spec.vmin), hi = Math.log10(spec.vmax);
      for (var e = Math.ceil(lo); e <= Math.floor(hi); e++) out.push(Math.pow(10, e));
      if (out.length < 2) out = [spec.vmin, spec.vmax];
    } else {
      for (var k = 0; k <= 4; k++) out.push(spec.vmin + (spec.vmax - spec.vmin) * k / 4);
    }
    return out;
  }
  function drawColorbar() {
    var spec = viewByKey[S.view], box = el.colorbar, key = S.view + "|" + (spec.kind === "rgb" ? S.exposure : "");
    if (box.dataset.key === key) return;  // zoom and pan leave it as it is
    box.dataset.key = key;
    box.innerHTML = "";
    if (spec.kind === "rgb") {
      box.appendChild(h("div", {"class": "desc", text: spec.title + ": " + spec.description + ". Linear radiance x 2^EV (EV " +
        (S.exposure >= 0 ? "+" : "") + S.exposure.toFixed(1) + "), clamped to [0, 1], sRGB-encoded; EV 0 is the PNG previews."}));
      return;
    }
    var width = 320, c = h("canvas", {width: 256, height: 1, "class": "bar"});
    c.style.width = width + "px"; c.style.height = "14px"; c.style.imageRendering = "pixelated";
    var ctx = c.getContext("2d"), img = ctx.createImageData(256, 1), t = lut(spec.colormap);
    for (var i = 0; i < 256; i++) { img.data[4 * i] = t[3 * i]; img.data[4 * i + 1] = t[3 * i + 1]; img.data[4 * i + 2] = t[3 * i + 2]; img.data[4 * i + 3] = 255; }
    ctx.putImageData(img, 0, 0);
    var tk = h("div", {"class": "ticks"});
    tk.style.width = width + "px";
    ticks(spec).forEach(function (v) {
      var pos = colourIndex(v, spec) / 255;
      var s = h("span", {text: fmt(v, 3)});
      s.style.left = (pos * width) + "px";
      tk.appendChild(s);
    });
    box.appendChild(h("div", {"class": "scale", "data-view": spec.key, "data-vmin": spec.vmin, "data-vmax": spec.vmax,
                              "data-scale": spec.scale}, [c, tk]));
    box.appendChild(h("div", {"class": "desc", text: spec.title + " (" + spec.scale + " scale, " + fmt(spec.vmin, 3) + " to " +
      fmt(spec.vmax, 3) + ", one scale for all panels; values beyond take the end colours): " + spec.description + "."}));
  }

  // ------------------------------------------------------------------ hover readout
  function valueText(p, key, x, y) {
    var a = data[p.id][key];
    if (!a) return "–";
    var i = y * W + x;
    return viewByKey[key].kind === "rgb" ? fmt(a[3 * i], 4) + " " + fmt(a[3 * i + 1], 4) + " " + fmt(a[3 * i + 2], 4) : fmt(a[i], 4);
  }
  function readout() {
    figs.forEach(function (f, i) {
      var hv = S.hover;
      f.readout.textContent = hv ? "(" + hv.x + ", " + hv.y + ") " + viewByKey[S.view].title + ": " +
        valueText(D.panels[i], S.view, hv.x, hv.y) : "hover for pixel values";
    });
  }

  // ------------------------------------------------------------------ crop inspector
  function cropNumbers(p) {
    var c = S.crop, rgbKey = viewByKey[S.view].kind === "rgb" ? S.view : "image";
    var ref = D.panels.filter(function (q) { return q.role === "reference"; })[0];
    var a = data[p.id][rgbKey], y = ref && data[ref.id][rgbKey], m = data[p.id][S.view];
    var sum = 0, se = 0, rse = 0, msum = 0, n = 0, eps = D.relmse_eps;
    for (var yy = c.y0; yy < c.y1; yy++) for (var xx = c.x0; xx < c.x1; xx++) {
      var i = yy * W + xx;
      if (a) for (var ch = 0; ch < 3; ch++) {
        var v = a[3 * i + ch];
        sum += v;
        if (y) { var d = v - y[3 * i + ch]; se += d * d; rse += d * d / (y[3 * i + ch] * y[3 * i + ch] + eps); }
      }
      if (m && viewByKey[S.view].kind === "scalar") msum += m[i];
      n++;
    }
    var out = {panel: p.id, view: rgbKey, pixels: n, mean: a ? sum / (3 * n) : null,
               rmse: a && y ? Math.sqrt(se / (3 * n)) : null, relmse: a && y ? rse / (3 * n) : null,
               map: viewByKey[S.view].kind === "scalar" ? S.view : null,
               mapMean: m && viewByKey[S.view].kind === "scalar" ? msum / n : null};
    return out;
  }
  function renderCrops() {
    var box = el.crops;
    box.innerHTML = "";
    S.cropStats = [];
    if (!S.crop) {
      el.cropNote.textContent = "Shift-drag on any panel (or press the crop button, then drag) to select a region: " +
        "the same pixels of every panel appear here, magnified, with their numbers. c clears it.";
      return;
    }
    var c = S.crop, cw = c.x1 - c.x0, chh = c.y1 - c.y0;
    var k = Math.min(240 / cw, 240 / chh);
    if (k >= 1) k = Math.floor(k);
    el.cropNote.textContent = "Crop x " + c.x0 + ".." + (c.x1 - 1) + ", y " + c.y0 + ".." + (c.y1 - 1) + " (" + cw + "x" + chh +
      " pixels). Mean and RMSE/relMSE against the reference over the crop's pixels and channels, of the " +
      (viewByKey[S.view].kind === "rgb" ? viewByKey[S.view].title : "image") + " view" +
      (viewByKey[S.view].kind === "scalar" ? "; and the mean of the " + viewByKey[S.view].title + " map." : ".");
    D.panels.forEach(function (p) {
      var cv = h("canvas", {width: Math.max(1, Math.round(cw * k)), height: Math.max(1, Math.round(chh * k))});
      var ctx = cv.getContext("2d"), src = viewCanvas(p, S.view);
      ctx.fillStyle = "#202022"; ctx.fillRect(0, 0, cv.width, cv.height);
      ctx.imageSmoothingEnabled = false;
      if (src) ctx.drawImage(src, c.x0, c.y0, cw, chh, 0, 0, cv.width, cv.height);
      var st = cropNumbers(p);
      S.cropStats.push(st);
      var dl = h("dl", {"class": "numbers"}, [
        h("dt", {text: "mean"}), h("dd", {text: fmt(st.mean, 5)}),
        h("dt", {text: "RMSE"}), h("dd", {text: p.role === "reference" ? "(reference)" : fmt(st.rmse, 5)}),
        h("dt", {text: "relMSE"}), h("dd", {text: p.role === "reference" ? "(reference)" : fmt(st.relmse, 5)})]);
      if (st.map) { dl.appendChild(h("dt", {text: viewByKey[st.map].title})); dl.appendChild(h("dd", {text: fmt(st.mapMean, 5)})); }
      box.appendChild(h("figure", {"data-panel": p.id}, [h("div", {"class": "ptitle", title: p.label + " " + p.sublabel},
        [p.label, p.sublabel ? h("span", {"class": "sub", text: p.sublabel}) : null]), cv, dl]));
    });
  }

  // ------------------------------------------------------------------ input
  function bindCanvas(i) {
    var c = figs[i].canvas, drag = null;
    c.addEventListener("wheel", function (e) {
      e.preventDefault();
      var p = canvasPoint(e, c), before = toImage(c, p);
      var dy = e.deltaY * (e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1);
      S.zoom = Math.min(maxZoom(c), Math.max(0.5, S.zoom * Math.exp(-dy * 0.0015)));
      var s = pixelScale(c);
      S.cx = before.x - (p.x - c.width / 2) / s;
      S.cy = before.y - (p.y - c.height / 2) / s;
      update();
    }, {passive: false});
    c.addEventListener("pointerdown", function (e) {
      if (e.button !== 0) return;
      c.setPointerCapture(e.pointerId);
      var p = canvasPoint(e, c);
      drag = {crop: e.shiftKey || el.cropBtn.classList.contains("on"), start: toImage(c, p), last: p};
      c.classList.add("dragging");
    });
    c.addEventListener("pointermove", function (e) {
      var p = canvasPoint(e, c), q = toImage(c, p);
      var x = Math.floor(q.x), y = Math.floor(q.y);
      S.hover = (x >= 0 && y >= 0 && x < W && y < H) ? {x: x, y: y} : null;
      if (drag && drag.crop) {
        setCrop(drag.start, q, false);
      } else if (drag) {
        var s = pixelScale(c);
        S.cx -= (p.x - drag.last.x) / s; S.cy -= (p.y - drag.last.y) / s;
        drag.last = p;
        drawAll();
      }
      readout();
    });
    function end(e) {
      if (!drag) return;
      if (drag.crop) setCrop(drag.start, toImage(c, canvasPoint(e, c)), true);
      drag = null;
      c.classList.remove("dragging");
    }
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("pointerleave", function () { if (!drag) { S.hover = null; readout(); } });
    c.addEventListener("dblclick", function () { resetView(); update(); });
  }
  function setCrop(a, b, done) {
    var x0 = Math.max(0, Math.min(W - 1, Math.floor(Math.min(a.x, b.x)))), y0 = Math.max(0, Math.min(H - 1, Math.floor(Math.min(a.y, b.y))));
    var x1 = Math.max(x0 + 1, Math.min(W, Math.ceil(Math.max(a.x, b.x)))), y1 = Math.max(y0 + 1, Math.min(H, Math.ceil(Math.max(a.y, b.y))));
    S.crop = {x0: x0, y0: y0, x1: x1, y1: y1};
    drawAll();
    if (done) renderCrops();
  }
  function cycleView(step) {
    var keys = S.views, i = keys.indexOf(S.view);
    setView(keys[(i + step + keys.length) % keys.length]);
  }
  function setView(key) {
    S.view = key;
    if (viewByKey[key].kind === "scalar") S.lastMap = key;
    update({crop: true});
  }
  function setExposure(ev) {
    S.exposure = Math.max(-20, Math.min(20, Math.round(ev * 10) / 10));
    update({crop: true});
  }
  function selectPanel(i, mode) {
    if (i < 0 || i >= NP) return;
    S.active = i;
    if (mode) S.mode = mode;
    update({layout: true});
  }
  function onKey(e) {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    var t = e.target;
    if (t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.tagName === "SELECT") && t.type !== "range") return;
    var k = e.key;
    if (/^[1-9]$/.test(k)) selectPanel(+k - 1, "single");
    else if (k === "g") selectPanel(S.active, S.mode === "single" ? "grid" : "single");
    else if (k === "ArrowRight" || k === "]") selectPanel((S.active + 1) % NP, "single");
    else if (k === "ArrowLeft" || k === "[") selectPanel((S.active - 1 + NP) % NP, "single");
    else if (k === "m" || k === "ArrowDown") cycleView(1);
    else if (k === "M" || k === "ArrowUp") cycleView(-1);
    else if (k === "i") setView(S.view !== "image" ? "image" : (S.lastMap || S.views[1] || "image"));
    else if (k === "+" || k === "=") setExposure(S.exposure + 0.5);
    else if (k === "-" || k === "_") setExposure(S.exposure - 0.5);
    else if (k === "e") setExposure(0);
    else if (k === "r") { resetView(); update(); }
    else if (k === "c") { S.crop = null; update({crop: true}); }
    else if (k === "?") el.help.hidden = !el.help.hidden;
    else return;
    e.preventDefault();
  }

  // ------------------------------------------------------------------ the page's sections
  function buildViewer() {
    var viewBtns = D.views.map(function (v, i) {
      return h("button", {"data-view": v.key, title: v.description, text: v.title, onclick: function () { setView(v.key); }});
    });
    el.expRange = h("input", {type: "range", min: "-10", max: "10", step: "0.1", value: "0", id: "exposure",
                              "aria-label": "exposure in EV stops", oninput: function () { setExposure(+el.expRange.value); }});
    el.expOut = h("output", {"for": "exposure"});
    el.layoutBtn = h("button", {id: "layout", onclick: function () { selectPanel(S.active, S.mode === "single" ? "grid" : "single"); }});
    el.cropBtn = h("button", {id: "crop-tool", text: "crop", title: "drag to select a crop (or shift-drag at any time)",
                              onclick: function () { el.cropBtn.classList.toggle("on"); }});
    el.zoomOut = h("span", {"class": "mono zoom"});
    var bar = h("div", {"class": "toolbar"}, [
      h("div", {"class": "group views"}, [h("span", {text: "view:"})].concat(viewBtns)),
      h("div", {"class": "group"}, [h("label", {"for": "exposure", text: "exposure"}), el.expRange, el.expOut,
        h("button", {text: "0 EV", onclick: function () { setExposure(0); }})]),
      h("div", {"class": "group"}, [el.layoutBtn, h("button", {id: "fit", text: "fit (r)", onclick: function () { resetView(); update(); }}),
        el.cropBtn, el.zoomOut])]);
    el.viewBtns = viewBtns;
    el.tabs = h("div", {"class": "tabs"}, D.panels.map(function (p, i) {
      return h("button", {text: (i < 9 ? (i + 1) + " " : "") + p.label + (p.sublabel ? " (" + p.sublabel + ")" : ""),
                          onclick: function () { selectPanel(i, "single"); }});
    }));
    el.panels = h("div", {id: "panels"});
    D.panels.forEach(function (p, i) {
      var canvas = h("canvas", {"data-panel": p.id, "aria-label": p.label});
      var readoutEl = h("div", {"class": "readout"});
      var dl = h("dl", {"class": "numbers"});
      p.numbers.forEach(function (n) {
        dl.appendChild(h("dt", {text: n.title}));
        dl.appendChild(h("dd", {text: n.text, "data-key": n.key || "", "data-value": n.value == null ? "" : String(n.value)}));
      });
      var title = h("div", {"class": "ptitle", title: p.label + (p.sublabel ? " (" + p.sublabel + ")" : "")}, [
        i < 9 ? h("kbd", {text: String(i + 1)}) : null, " " + p.label, p.sublabel ? h("span", {"class": "sub", text: p.sublabel}) : null]);
      var fig = h("figure", {"class": "panel", "data-panel": p.id, "data-role": p.role}, [title, canvas, readoutEl, dl]);
      el.panels.appendChild(fig);
      figs.push({fig: fig, canvas: canvas, readout: readoutEl});
    });
    el.colorbar = h("div", {"class": "colorbar"});
    el.help = h("p", {"class": "help"});
    el.help.innerHTML = "<kbd>1</kbd>-<kbd>9</kbd> flip to panel, <kbd>&larr;</kbd> <kbd>&rarr;</kbd> previous / next panel, " +
      "<kbd>g</kbd> all panels / one, <kbd>m</kbd> <kbd>M</kbd> (<kbd>&darr;</kbd> <kbd>&uarr;</kbd>) next / previous view, " +
      "<kbd>i</kbd> image &harr; last map, <kbd>+</kbd> <kbd>-</kbd> exposure &plusmn;0.5 EV, <kbd>e</kbd> exposure 0, " +
      "wheel zoom (to single pixels, nearest neighbour), drag pan, double-click or <kbd>r</kbd> fit, shift-drag crop, " +
      "<kbd>c</kbd> clear crop, <kbd>?</kbd> hide this help. Zoom, pan, view and exposure are shared by all panels.";
    el.crops = h("div", {id: "crops"});
    el.cropNote = h("p", {"class": "note"});
    return [h("section", {id: "viewer"}, [h("h2", {text: "Images"}), bar, el.colorbar, el.tabs, el.panels, el.help]),
            h("section", {id: "crop"}, [h("h2", {text: "Crop inspector"}), el.cropNote, el.crops])];
  }
  function buildTable() {
    var T = D.table, best = T.best || {}, tbody = h("tbody"), ths = [];
    var rows = T.rows.map(function (r, ri) {
      var tr = h("tr", {"data-row": String(ri)});
      T.columns.forEach(function (c) {
        var cell = r[c.key] || {text: "", value: null};
        var isBest = (best[c.key] || []).indexOf(ri) >= 0;
        var td = h("td", {"class": (c.kind === "number" ? "num" : "") + (isBest ? " best" : ""), "data-col": c.key,
                          "data-value": cell.value == null ? "" : String(cell.value), text: cell.text,
                          title: isBest ? "best mean in this column" : ""});
        if (cell.se != null) td.setAttribute("data-se", String(cell.se));
        tr.appendChild(td);
      });
      return {tr: tr, r: r, i: ri};
    });
    function sortBy(ci) {
      var c = T.columns[ci], dir = S.sort && S.sort.key === c.key && S.sort.dir === "ascending" ? "descending" : "ascending";
      S.sort = {key: c.key, dir: dir};
      var sign = dir === "ascending" ? 1 : -1;
      rows.sort(function (a, b) {
        var x = a.r[c.key] || {}, y = b.r[c.key] || {};
        var vx = c.kind === "number" ? x.value : x.text, vy = c.kind === "number" ? y.value : y.text;
        if (vx == null && vy == null) return a.i - b.i;
        if (vx == null) return 1;
        if (vy == null) return -1;
        var d = c.kind === "number" ? vx - vy : String(vx).localeCompare(String(vy), undefined, {numeric: true});
        return d !== 0 ? sign * d : a.i - b.i;
      });
      rows.forEach(function (row) { tbody.appendChild(row.tr); });
      ths.forEach(function (th, j) { if (j === ci) th.setAttribute("aria-sort", dir); else th.removeAttribute("aria-sort"); });
    }
    var head = h("tr", null, T.columns.map(function (c, ci) {
      var th = h("th", {"data-col": c.key, title: c.better ? c.better + " is better; click to sort" : "click to sort", text: c.title,
                        onclick: function () { sortBy(ci); }});
      ths.push(th);
      return th;
    }));
    rows.forEach(function (row) { tbody.appendChild(row.tr); });
    return h("section", {id: "results"}, [h("h2", {text: "Results"}),
      h("table", {"class": "results"}, [h("thead", null, [head]), tbody]), h("p", {"class": "note", text: T.note})]);
  }
  function buildPlots() {
    if (!D.plots.length) return null;
    return h("section", {id: "plots"}, [h("h2", {text: "Plots"}), h("div", {"class": "plots"}, D.plots.map(function (p) {
      return h("figure", null, [h("img", {src: p.path, alt: p.title}), h("figcaption", {text: p.title + " (" + p.path + ")"})]);
    }))]);
  }
  function buildFiles() {
    return h("section", {id: "files"}, [h("h2", {text: "Files"}), h("div", null, D.panels.map(function (p) {
      return h("div", {"data-panel": p.id}, [h("strong", {text: p.label + (p.sublabel ? " (" + p.sublabel + ")" : "")}),
        h("ul", {"class": "files"}, p.files.map(function (f) {
          return h("li", null, [f.what + ": ", h("a", {href: f.path}, [h("code", {text: f.path})])]);
        }))]);
    }))]);
  }
  function buildProvenance() {
    var parts = [h("h2", {text: "Provenance"})];
    D.provenance.forEach(function (sec) {
      parts.push(h("h3", {text: sec.title}));
      if (sec.text != null) parts.push(h("pre", {"class": "config", text: sec.text}));
      else parts.push(h("table", {"class": "kv"}, [h("tbody", null, sec.items.map(function (kv) {
        return h("tr", null, [h("td", {text: String(kv[0])}), h("td", {"class": "mono", text: kv[1] == null ? "" : String(kv[1])})]);
      }))]));
    });
    parts.push(h("h3", {text: "Conventions"}));
    parts.push(h("ul", {"class": "conventions"}, D.conventions.map(function (t) { return h("li", {text: t}); })));
    return h("section", {id: "provenance"}, parts);
  }

  // ------------------------------------------------------------------ start
  function start() {
    if (!D) { fail("page/data.js did not load"); return; }
    W = D.width; H = D.height; NP = D.panels.length;
    D.views.forEach(function (v) { viewByKey[v.key] = v; });
    S.panels = D.panels.map(function (p) { return p.id; });
    S.views = D.views.map(function (v) { return v.key; });
    S.lastMap = (D.views.filter(function (v) { return v.kind === "scalar"; })[0] || {}).key || null;
    resetView();
    var loading = app.querySelector(".loading");
    if (loading) loading.remove();
    app.appendChild(h("header", null, [h("h1", {text: D.title}), h("p", {"class": "subtitle", text: D.subtitle})]));
    if (!NP) { fail("no panels: no finished run has an image"); return; }
    buildViewer().forEach(function (s) { app.appendChild(s); });
    app.appendChild(buildTable());
    [buildPlots(), buildFiles(), buildProvenance()].forEach(function (s) { if (s) app.appendChild(s); });
    decodeAll().then(function () {
      figs.forEach(function (f, i) { bindCanvas(i); });
      document.addEventListener("keydown", onKey);
      window.addEventListener("resize", function () { update({layout: true}); });
      update({layout: true, crop: true});
      S.ready = true;
      app.dataset.state = "ready";
    }).catch(function (e) { fail(e && e.message ? e.message : String(e)); });
  }
  window.reuseViewer = {state: S, imageToClient: imageToClient, clientToImage: clientToImage, data: function (id, key) { return data[id] && data[id][key]; },
                        setView: setView, setExposure: setExposure, selectPanel: selectPanel};
  try { start(); } catch (e) { fail(e && e.message ? e.message : String(e)); }
})();
