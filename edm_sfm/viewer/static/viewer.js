/* edm-sfm viewer: the point cloud, the panoramas by their poses, the view graph and localised queries in plain
 * WebGL 1, and an inside-the-sphere view of one panorama with the other panoramas drawn where it sees them.
 * Reads window.EDM_DATA (data.js) and window.EDM (edm_math.js); a panorama's thumbnail comes as a script
 * panos/NAME.js calling EDM_PANO(name, data URL), so that the page also works from file://.
 * Written for this project (no code copied from elsewhere); Apache-2.0 as the package.
 */
(function () {
  "use strict";
  var E = window.EDM, data = window.EDM_DATA;
  var QUERY_COLOUR = [0.95, 0.2, 0.95], PAIR_COLOUR = [0.35, 0.6, 1.0], ROTATION_PAIR_COLOUR = [1.0, 0.6, 0.2];
  var GRAPH_ALPHA = 0.45; // the view graph's lines, faint: many pairs would hide the panoramas' markers

  function $(id) { return document.getElementById(id); }

  function fail(message) {
    $("status").textContent = message;
    document.body.dataset.loaded = "error: " + message;
  }

  // A script error anywhere on the page, kept where a test (or a person in the inspector) can read it.
  window.addEventListener("error", function (e) {
    document.body.dataset.error = String(e.message || e) + (e.filename ? " (" + e.filename + ":" + e.lineno + ")" : "");
  });

  // --- WebGL plumbing --------------------------------------------------------------------------------------

  function program(gl, vertex, fragment) {
    function shader(type, source) {
      var s = gl.createShader(type);
      gl.shaderSource(s, source);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    }
    var p = gl.createProgram();
    gl.attachShader(p, shader(gl.VERTEX_SHADER, vertex));
    gl.attachShader(p, shader(gl.FRAGMENT_SHADER, fragment));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    return p;
  }

  function buffer(gl, array) {
    var b = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, b);
    gl.bufferData(gl.ARRAY_BUFFER, array, gl.STATIC_DRAW);
    return b;
  }

  var COLOURED_VS = "attribute vec3 position; attribute vec3 colour; uniform mat4 mvp; uniform float size;" +
    "varying vec3 vColour; void main() { gl_Position = mvp * vec4(position, 1.0); gl_PointSize = size;" +
    "vColour = colour; }";
  var COLOURED_FS = "precision mediump float; varying vec3 vColour; uniform float alpha;" +
    "void main() { gl_FragColor = vec4(vColour, alpha); }";

  // Draw `count` vertices of (position, colour) buffers; colours are normalised uint8 or float; alpha < 1 blends.
  function drawColoured(gl, p, mvp, buffers, mode, size, alpha) {
    gl.useProgram(p);
    gl.uniformMatrix4fv(gl.getUniformLocation(p, "mvp"), false, mvp);
    gl.uniform1f(gl.getUniformLocation(p, "size"), size || 1);
    gl.uniform1f(gl.getUniformLocation(p, "alpha"), alpha || 1);
    if (alpha && alpha < 1) {
      gl.enable(gl.BLEND);
      gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    } else {
      gl.disable(gl.BLEND);
    }
    var pos = gl.getAttribLocation(p, "position"), col = gl.getAttribLocation(p, "colour");
    gl.bindBuffer(gl.ARRAY_BUFFER, buffers.position);
    gl.enableVertexAttribArray(pos);
    gl.vertexAttribPointer(pos, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, buffers.colour);
    gl.enableVertexAttribArray(col);
    gl.vertexAttribPointer(col, 3, buffers.bytes ? gl.UNSIGNED_BYTE : gl.FLOAT, !!buffers.bytes, 0, 0);
    gl.drawArrays(mode, 0, buffers.count);
  }

  // --- the scene's geometry ----------------------------------------------------------------------------------

  function circle(out, colours, centre, a, b, radius, colour) { // in the plane of the unit vectors a, b
    var n = 32;
    for (var k = 0; k < n; k++) {
      for (var j = 0; j < 2; j++) {
        var angle = 2 * Math.PI * (k + j) / n;
        out.push.apply(out, E.add(centre, E.add(E.scale(a, radius * Math.cos(angle)), E.scale(b, radius * Math.sin(angle)))));
        colours.push.apply(colours, colour);
      }
    }
  }

  function segment(out, colours, p, q, colour) {
    out.push(p[0], p[1], p[2], q[0], q[1], q[2]);
    colours.push.apply(colours, colour.concat(colour));
  }

  // A panorama: its horizon (the camera's x-z plane) as a circle, the forward direction (z) and up (-y).
  function marker(out, colours, camera, size, colour) {
    var x = E.rotateBack(camera.rotation, [1, 0, 0]), z = E.rotateBack(camera.rotation, [0, 0, 1]);
    var up = E.rotateBack(camera.rotation, [0, -1, 0]);
    circle(out, colours, camera.centre, x, z, size, colour);
    segment(out, colours, camera.centre, E.add(camera.centre, E.scale(z, 1.8 * size)), colour);
    segment(out, colours, camera.centre, E.add(camera.centre, E.scale(up, size)), colour);
  }

  function lines(gl, positions, colours) {
    return {position: buffer(gl, new Float32Array(positions)), colour: buffer(gl, new Float32Array(colours)),
            count: positions.length / 3};
  }

  // Text at (x, y), or lower down by lines of `line` pixels where it would overlap a label of `placed` ([x, y,
  // width] of those drawn; it is added).
  function fillLabel(ctx, placed, text, x, y, line) {
    var width = ctx.measureText(text).width || 0;
    for (var k = 0; k < placed.length; k++) {
      var o = placed[k];
      if (Math.abs(o[1] - y) < line && x < o[0] + o[2] && o[0] < x + width) { y = o[1] + line; k = -1; }
    }
    placed.push([x, y, width]);
    ctx.fillText(text, x, y);
  }

  // --- the 3-D view ---------------------------------------------------------------------------------------------

  function Scene(canvas, overlay) {
    var gl = canvas.getContext("webgl", {antialias: true});
    if (!gl) throw new Error("WebGL is not available in this browser");
    this.gl = gl;
    this.canvas = canvas;
    this.overlay = overlay;
    this.program = program(gl, COLOURED_VS, COLOURED_FS);
    this.xyz = data.points.xyz ? E.float32s(data.points.xyz) : new Float32Array(0);
    this.rgb = data.points.rgb ? E.decodeBase64(data.points.rgb) : new Uint8Array(0);
    this.points = {position: buffer(gl, this.xyz), colour: buffer(gl, this.rgb), bytes: true, count: this.xyz.length / 3};
    var bounds = E.sceneBounds(data.cameras, this.xyz);
    this.bounds = bounds;
    var errors = data.cameras.map(function (c) { return c.error_px; }).filter(function (e) { return e !== null; });
    this.errorRange = [0, Math.max(1, Math.max.apply(null, errors.concat([0])))];
    var size = 0.04 * bounds.radius, positions = [], colours = [], self = this;
    data.cameras.forEach(function (c) { marker(positions, colours, c, size, E.errorColour(c.error_px, 0, self.errorRange[1])); });
    data.queries.forEach(function (q) {
      if (!q.ok) return;
      marker(positions, colours, q, size, QUERY_COLOUR);
      var s = 2 * q.sigma_position; // 2 sigma: about 95 % of the position error is inside
      circle(positions, colours, q.centre, [1, 0, 0], [0, 1, 0], s, QUERY_COLOUR);
      circle(positions, colours, q.centre, [0, 1, 0], [0, 0, 1], s, QUERY_COLOUR);
      circle(positions, colours, q.centre, [1, 0, 0], [0, 0, 1], s, QUERY_COLOUR);
    });
    this.markers = lines(gl, positions, colours);
    positions = [];
    colours = [];
    data.pairs.forEach(function (p) {
      segment(positions, colours, data.cameras[p[0]].centre, data.cameras[p[1]].centre,
              p[3] === "pure_rotation" ? ROTATION_PAIR_COLOUR : PAIR_COLOUR);
    });
    this.graph = lines(gl, positions, colours);
    // orbit about the scene's centre, in a frame whose third axis is the cameras' mean up
    var up = E.unit(data.up), ref = Math.abs(up[0]) < 0.9 ? [1, 0, 0] : [0, 0, 1];
    this.up = up;
    this.e1 = E.unit(E.cross(up, E.cross(ref, up)));
    this.e2 = E.cross(up, this.e1);
    this.reset();
  }

  Scene.prototype.reset = function () {
    this.target = this.bounds.centre.slice();
    this.distance = 2.2 * this.bounds.radius;
    this.yaw = 0.6;
    this.pitch = 0.6;
  };

  Scene.prototype.eye = function () {
    var c = Math.cos(this.pitch);
    var d = E.add(E.add(E.scale(this.e1, c * Math.cos(this.yaw)), E.scale(this.e2, c * Math.sin(this.yaw))),
                  E.scale(this.up, Math.sin(this.pitch)));
    return E.add(this.target, E.scale(d, this.distance));
  };

  Scene.prototype.draw = function (options) {
    var gl = this.gl, canvas = this.canvas, ratio = window.devicePixelRatio || 1;
    var w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.round(w * ratio) || canvas.height !== Math.round(h * ratio)) {
      canvas.width = this.overlay.width = Math.round(w * ratio);
      canvas.height = this.overlay.height = Math.round(h * ratio);
    }
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.08, 0.08, 0.1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    var near = Math.max(1e-4, this.distance * 0.01), far = this.distance + 20 * this.bounds.radius;
    this.mvp = E.multiply(E.perspective(Math.PI / 4, w / Math.max(h, 1), near, far), E.lookAt(this.eye(), this.target, this.up));
    if (options.points) drawColoured(gl, this.program, this.mvp, this.points, gl.POINTS, options.pointSize * ratio);
    if (options.graph) drawColoured(gl, this.program, this.mvp, this.graph, gl.LINES, 1, GRAPH_ALPHA);
    drawColoured(gl, this.program, this.mvp, this.markers, gl.LINES);
    var ctx = this.overlay.getContext("2d"), self = this;
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, w, h);
    if (!options.labels) return;
    ctx.font = "12px sans-serif";
    var placed = [];
    function label(text, p, colour) {
      var s = E.project(self.mvp, p, w, h);
      if (!s || s[2] > 1) return;
      ctx.fillStyle = colour;
      fillLabel(ctx, placed, text, s[0] + 6, s[1] - 6, 13);
    }
    data.cameras.forEach(function (c) { label(c.name, c.centre, "#eee"); });
    data.queries.forEach(function (q) { if (q.ok) label(q.name + " (query)", q.centre, "#f3f"); });
  };

  // The camera whose centre is drawn within `radius` CSS pixels of (x, y), or -1.
  Scene.prototype.pick = function (x, y, radius) {
    var w = this.canvas.clientWidth, h = this.canvas.clientHeight, best = -1, bestD = radius, self = this;
    data.cameras.forEach(function (c, k) {
      var s = E.project(self.mvp, c.centre, w, h);
      if (!s) return;
      var d = Math.hypot(s[0] - x, s[1] - y);
      if (d < bestD) { bestD = d; best = k; }
    });
    return best;
  };

  // --- inside a panorama ------------------------------------------------------------------------------------

  var PANO_VS = "attribute vec2 corner; varying vec2 ndc; void main() { ndc = corner; gl_Position = vec4(corner, 0.0, 1.0); }";
  var PANO_FS = "precision highp float; varying vec2 ndc; uniform mat3 camFromView; uniform vec2 tanHalf;" +
    "uniform sampler2D pano; void main() {" +
    "vec3 d = normalize(camFromView * vec3(ndc.x * tanHalf.x, -ndc.y * tanHalf.y, 1.0));" +
    "float theta = atan(d.x, d.z); float phi = asin(clamp(d.y, -1.0, 1.0));" +
    "gl_FragColor = texture2D(pano, vec2(theta / 6.28318530718 + 0.5, phi / 3.14159265359 + 0.5)); }";

  var panoUrls = {}, panoWaiting = {};
  window.EDM_PANO = function (name, url) {
    panoUrls[name] = url;
    (panoWaiting[name] || []).forEach(function (f) { f(url); });
    delete panoWaiting[name];
  };

  function loadPano(camera, done) {
    if (panoUrls[camera.name]) return done(panoUrls[camera.name]);
    if (!camera.pano) return done(null);
    if (!panoWaiting[camera.name]) {
      panoWaiting[camera.name] = [];
      var script = document.createElement("script");
      script.src = camera.pano;
      script.onerror = function () { window.EDM_PANO(camera.name, null); };
      document.head.appendChild(script);
    }
    panoWaiting[camera.name].push(done);
  }

  function PanoView(canvas, overlay, strip) {
    var gl = canvas.getContext("webgl");
    if (!gl) throw new Error("WebGL is not available in this browser (for a second canvas)");
    this.gl = gl;
    this.canvas = canvas;
    this.overlay = overlay;
    this.strip = strip;
    this.program = program(gl, PANO_VS, PANO_FS);
    this.quad = buffer(gl, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]));
    this.texture = gl.createTexture();
    this.image = null;
    this.camera = null;
    this.state = "";
  }

  PanoView.prototype.open = function (camera) {
    var self = this;
    this.camera = camera;
    this.image = null;
    this.state = "loading";
    this.yaw = 0;
    this.pitch = 0;
    this.fov = 90 * Math.PI / 180;
    $("pano-title").textContent = camera.name + (camera.error_px !== null ? "  (mean reprojection error " +
      camera.error_px.toFixed(2) + " px, " + camera.observations + " observations)" : "");
    loadPano(camera, function (url) {
      if (self.camera !== camera) return;
      if (!url) {
        $("pano-title").textContent = camera.name + ": no thumbnail (image not found)";
        self.state = "no picture";
        return self.draw();
      }
      var image = new Image();
      image.onload = function () {
        if (self.camera !== camera) return;
        var gl = self.gl;
        gl.bindTexture(gl.TEXTURE_2D, self.texture);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, image);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
        self.image = image;
        self.state = "picture shown";
        self.draw();
      };
      image.src = url;
    });
    this.draw();
  };

  // The other panoramas and the localised queries as seen from this one: name, ERP pixel, view-frame bearing.
  PanoView.prototype.others = function () {
    var here = this.camera, size = here.size, found = [];
    data.cameras.concat(data.queries.filter(function (q) { return q.ok; })).forEach(function (c) {
      if (c === here) return;
      var seen = E.seenFrom(here, c.centre, size[0], size[1]);
      found.push({name: c.name, query: c.sigma_position !== undefined, bearing: seen.bearing,
                  u: seen.pixel[0] / size[0], v: seen.pixel[1] / size[1], distance: seen.distance});
    });
    return found;
  };

  PanoView.prototype.draw = function () {
    if (!this.camera) return;
    var gl = this.gl, canvas = this.canvas, ratio = window.devicePixelRatio || 1;
    var w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.round(w * ratio) || canvas.height !== Math.round(h * ratio)) {
      canvas.width = this.overlay.width = Math.round(w * ratio);
      canvas.height = this.overlay.height = Math.round(h * ratio);
    }
    var tanY = Math.tan(this.fov / 2), tanX = tanY * w / Math.max(h, 1);
    var R = E.lookRotation(this.yaw, this.pitch);
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.15, 0.15, 0.15, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    if (this.image) {
      var p = this.program;
      gl.useProgram(p);
      // mat3 uniforms are column-major: the transpose of the row-major R
      gl.uniformMatrix3fv(gl.getUniformLocation(p, "camFromView"), false,
                          new Float32Array([R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8]]));
      gl.uniform2f(gl.getUniformLocation(p, "tanHalf"), tanX, tanY);
      gl.bindTexture(gl.TEXTURE_2D, this.texture);
      gl.uniform1i(gl.getUniformLocation(p, "pano"), 0);
      var corner = gl.getAttribLocation(p, "corner");
      gl.bindBuffer(gl.ARRAY_BUFFER, this.quad);
      gl.enableVertexAttribArray(corner);
      gl.vertexAttribPointer(corner, 2, gl.FLOAT, false, 0, 0);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
    var ctx = this.overlay.getContext("2d"), others = this.others(), inView = 0, placed = [];
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, w, h);
    ctx.font = "13px sans-serif";
    ctx.lineWidth = 2;
    others.forEach(function (o) {
      var d = E.rotateBack(R, o.bearing); // the view frame: R is camera_from_view
      if (d[2] <= 1e-6) return;
      var x = (d[0] / d[2] / tanX * 0.5 + 0.5) * w, y = (d[1] / d[2] / tanY * 0.5 + 0.5) * h;
      if (x >= 0 && x <= w && y >= 0 && y <= h) inView++;
      ctx.strokeStyle = ctx.fillStyle = o.query ? "#f3f" : "#ff0";
      ctx.beginPath();
      ctx.arc(x, y, 7, 0, 2 * Math.PI);
      ctx.stroke();
      fillLabel(ctx, placed, o.name + " " + o.distance.toFixed(2), x + 10, y - 8, 15);
    });
    this.drawStrip(others);
    document.body.dataset.pano = this.camera.name + ": " + this.state + ", " + others.length + " others marked, " +
      inView + " in view";
  };

  // The whole ERP, small, with the other panoramas' pixels marked and the current view's centre.
  PanoView.prototype.drawStrip = function (others) {
    var ctx = this.strip.getContext("2d"), w = this.strip.width, h = this.strip.height, placed = [];
    ctx.fillStyle = "#333";
    ctx.fillRect(0, 0, w, h);
    if (this.image) ctx.drawImage(this.image, 0, 0, w, h);
    ctx.font = "11px sans-serif";
    others.forEach(function (o) {
      ctx.strokeStyle = ctx.fillStyle = o.query ? "#f3f" : "#ff0";
      ctx.beginPath();
      ctx.arc(o.u * w, o.v * h, 4, 0, 2 * Math.PI);
      ctx.stroke();
      fillLabel(ctx, placed, o.name, o.u * w + 5, o.v * h - 4, 12);
    });
    var centre = E.bearingToPixel(E.rotate(E.lookRotation(this.yaw, this.pitch), [0, 0, 1]), w, h);
    ctx.strokeStyle = "#0ff";
    ctx.strokeRect(centre[0] - 6, centre[1] - 6, 12, 12);
  };

  // --- the page -------------------------------------------------------------------------------------------------

  function dragging(element, onDrag, onClick) {
    var last = null, moved = 0;
    element.addEventListener("mousedown", function (e) { last = [e.clientX, e.clientY, e.button, e.shiftKey]; moved = 0; });
    window.addEventListener("mousemove", function (e) {
      if (!last) return;
      var dx = e.clientX - last[0], dy = e.clientY - last[1];
      moved += Math.abs(dx) + Math.abs(dy);
      onDrag(dx, dy, last[2] === 2 || last[3]);
      last[0] = e.clientX;
      last[1] = e.clientY;
    });
    window.addEventListener("mouseup", function (e) {
      if (last && moved < 4 && onClick) {
        var r = element.getBoundingClientRect();
        onClick(e.clientX - r.left, e.clientY - r.top);
      }
      last = null;
    });
    element.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  }

  function sidebar(scene, openPano) {
    var p = data.points;
    $("summary").textContent = data.name + ": " + p.shown + " of " + p.total + " " + p.source + " points shown " +
      "(budget " + p.budget + "), " + data.cameras.length + " panoramas, " + data.pairs.length + " verified pairs";
    $("legend").textContent = "panorama colour: mean reprojection error, green 0 px to red " +
      scene.errorRange[1].toFixed(2) + " px; blue lines: verified pairs (orange: pure rotation)";
    var list = $("cameras");
    data.cameras.forEach(function (c, k) {
      var item = document.createElement("li"), rgb = E.errorColour(c.error_px, 0, scene.errorRange[1]);
      item.style.color = "rgb(" + rgb.map(function (v) { return Math.round(255 * v); }).join(",") + ")";
      item.textContent = c.name + "  " + (c.error_px === null ? "-" : c.error_px.toFixed(2) + " px");
      item.addEventListener("click", function () { openPano(k); });
      list.appendChild(item);
    });
    var queries = $("queries");
    data.queries.forEach(function (q) {
      var item = document.createElement("li");
      item.textContent = q.ok ? q.name + ": +- " + q.sigma_position.toPrecision(3) + " (1 sigma; circles: 2 sigma), " +
        q.sigma_rotation_deg.toPrecision(2) + " deg, " + q.inliers + " inliers" : q.name + ": not localised (" + q.reason + ")";
      queries.appendChild(item);
    });
    $("queries-box").style.display = data.queries.length ? "" : "none";
  }

  function start() {
    if (!data || !E) return fail("no data.js / edm_math.js next to index.html: run `edm-sfm view OUT` again");
    var scene, pano;
    try {
      scene = new Scene($("scene"), $("scene-labels"));
      pano = new PanoView($("pano"), $("pano-labels"), $("pano-strip"));
    } catch (error) {
      return fail(String(error.message || error));
    }
    var options = {points: true, graph: true, labels: true, pointSize: 2}, pending = false;
    function redraw() {
      if (pending) return;
      pending = true;
      window.requestAnimationFrame(function () { pending = false; scene.draw(options); if (pano.camera) pano.draw(); });
    }
    ["points", "graph", "labels"].forEach(function (name) {
      $("show-" + name).addEventListener("change", function (e) { options[name] = e.target.checked; redraw(); });
    });
    $("point-size").addEventListener("input", function (e) { options.pointSize = Number(e.target.value); redraw(); });
    $("reset").addEventListener("click", function () { scene.reset(); redraw(); });
    function openPano(k) {
      $("pano-box").style.display = "block";
      pano.open(data.cameras[k]);
      redraw();
    }
    function closePano() {
      $("pano-box").style.display = "none";
      pano.camera = null;
      delete document.body.dataset.pano;
    }
    function openFromHash() { // #pano=NAME (URL-encoded) opens that panorama, e.g. for a link or a test
      var match = /^#pano=(.+)$/.exec(window.location.hash), name = match && decodeURIComponent(match[1]);
      if (!match) return;
      for (var k = 0; k < data.cameras.length; k++) if (data.cameras[k].name === name) return openPano(k);
      document.body.dataset.pano = "error: no panorama " + name;
    }
    window.addEventListener("hashchange", openFromHash);
    $("pano-close").addEventListener("click", closePano);
    window.addEventListener("keydown", function (e) { if (e.key === "Escape") closePano(); });
    dragging($("scene-labels"), function (dx, dy, pan) {
      if (pan) {
        var eye = scene.eye(), forward = E.unit(E.sub(scene.target, eye));
        var right = E.unit(E.cross(forward, scene.up)), up = E.cross(right, forward);
        var s = scene.distance / scene.canvas.clientHeight;
        scene.target = E.add(scene.target, E.add(E.scale(right, -dx * s), E.scale(up, dy * s)));
      } else {
        scene.yaw -= dx * 0.008;
        scene.pitch = Math.max(-1.55, Math.min(1.55, scene.pitch + dy * 0.008));
      }
      redraw();
    }, function (x, y) {
      var k = scene.pick(x, y, 14);
      if (k >= 0) openPano(k);
    });
    $("scene-labels").addEventListener("wheel", function (e) {
      e.preventDefault();
      scene.distance *= Math.exp(e.deltaY * 0.001);
      redraw();
    }, {passive: false});
    dragging($("pano-labels"), function (dx, dy) {
      var k = pano.fov / pano.canvas.clientHeight;
      pano.yaw -= dx * k;
      pano.pitch = Math.max(-1.55, Math.min(1.55, pano.pitch + dy * k));
      redraw();
    });
    $("pano-labels").addEventListener("wheel", function (e) {
      e.preventDefault();
      pano.fov = Math.max(0.3, Math.min(2.2, pano.fov * Math.exp(e.deltaY * 0.001)));
      redraw();
    }, {passive: false});
    window.addEventListener("resize", redraw);
    sidebar(scene, openPano);
    scene.draw(options);
    $("status").textContent = "";
    document.body.dataset.loaded = E.loadedText(data, scene.points.count);
    openFromHash();
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
