/* edm-sfm viewer: the geometry, free of the DOM (it also runs under node, for the tests).
 *
 * The convention of edm_sfm/sphere.py: camera frame x right, y down, z forward; a pose is COLMAP's
 * cam_from_world (x_cam = R x_world + t, R row-major in 9 numbers); longitude theta = atan2(x, z),
 * latitude phi = asin(y / |b|); ERP pixel u = W (theta / 2 pi + 0.5), v = H (phi / pi + 0.5).
 * 4x4 matrices are column-major Float32Arrays, as WebGL takes them.
 * Written for this project (no code copied from elsewhere); Apache-2.0 as the package.
 */
(function (root) {
  "use strict";

  function decodeBase64(text) {
    var binary = atob(text);
    var bytes = new Uint8Array(binary.length);
    for (var i = 0; i < binary.length; i++) bytes[i] = binary.charCodeAt(i);
    return bytes;
  }

  function float32s(text) {
    var bytes = decodeBase64(text);
    return new Float32Array(bytes.buffer, 0, bytes.length / 4);
  }

  function rotate(R, v) { // R v
    return [R[0] * v[0] + R[1] * v[1] + R[2] * v[2],
            R[3] * v[0] + R[4] * v[1] + R[5] * v[2],
            R[6] * v[0] + R[7] * v[1] + R[8] * v[2]];
  }

  function rotateBack(R, v) { // R^T v: a camera-frame direction in the world
    return [R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
            R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
            R[2] * v[0] + R[5] * v[1] + R[8] * v[2]];
  }

  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function add(a, b) { return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]; }
  function scale(a, s) { return [a[0] * s, a[1] * s, a[2] * s]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { return Math.sqrt(dot(a, a)); }
  function unit(a) { var n = norm(a) || 1; return [a[0] / n, a[1] / n, a[2] / n]; }

  function bearingToPixel(b, width, height) {
    var theta = Math.atan2(b[0], b[2]);
    var phi = Math.asin(Math.max(-1, Math.min(1, b[1] / (norm(b) || 1))));
    return [width * (theta / (2 * Math.PI) + 0.5), height * (phi / Math.PI + 0.5)];
  }

  function pixelToBearing(u, v, width, height) {
    var theta = (u / width - 0.5) * 2 * Math.PI, phi = (v / height - 0.5) * Math.PI;
    return [Math.sin(theta) * Math.cos(phi), Math.sin(phi), Math.cos(theta) * Math.cos(phi)];
  }

  // Where a camera (rotation, centre) sees a world point: [bearing in its frame, ERP pixel (u, v)].
  function seenFrom(camera, point, width, height) {
    var b = rotate(camera.rotation, sub(point, camera.centre));
    return {bearing: b, pixel: bearingToPixel(b, width, height), distance: norm(b)};
  }

  function loadedText(data, shownPoints) {
    var text = shownPoints + " points, " + data.cameras.length + " cameras";
    var located = data.queries.filter(function (q) { return q.ok; }).length;
    return located ? text + ", " + located + " localised" : text;
  }

  // Reprojection error (px) -> RGB in 0..1: green at lo, yellow, red at hi and above.
  function errorColour(error, lo, hi) {
    if (error === null || error === undefined) return [0.6, 0.6, 0.6];
    var s = Math.max(0, Math.min(1, (error - lo) / ((hi - lo) || 1)));
    return s < 0.5 ? [2 * s, 0.85, 0.1] : [1, 0.85 * (2 - 2 * s), 0.1];
  }

  function perspective(fovy, aspect, near, far) {
    var f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
  }

  function lookAt(eye, target, up) {
    var z = unit(sub(eye, target)), x = unit(cross(up, z)), y = cross(z, x);
    return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
                             -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
  }

  function multiply(a, b) { // a b, column-major
    var out = new Float32Array(16);
    for (var c = 0; c < 4; c++) {
      for (var r = 0; r < 4; r++) {
        var s = 0;
        for (var k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        out[c * 4 + r] = s;
      }
    }
    return out;
  }

  // A world point through a view-projection matrix to canvas pixels [x, y, depth], null behind the eye.
  function project(m, p, width, height) {
    var x = m[0] * p[0] + m[4] * p[1] + m[8] * p[2] + m[12];
    var y = m[1] * p[0] + m[5] * p[1] + m[9] * p[2] + m[13];
    var z = m[2] * p[0] + m[6] * p[1] + m[10] * p[2] + m[14];
    var w = m[3] * p[0] + m[7] * p[1] + m[11] * p[2] + m[15];
    if (w <= 1e-9) return null;
    return [(x / w * 0.5 + 0.5) * width, (0.5 - y / w * 0.5) * height, z / w];
  }

  // The rotation (row-major 9) camera_from_view of a look inside a panorama: yaw about the camera's y axis
  // (positive: to the right), then pitch (positive: up, towards -y). View frame: x right, y down, z forward.
  function lookRotation(yaw, pitch) {
    var cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
    var Ry = [cy, 0, sy, 0, 1, 0, -sy, 0, cy];
    var Rx = [1, 0, 0, 0, cp, -sp, 0, sp, cp]; // z -> (0, -sin, cos): up for pitch > 0
    var out = [];
    for (var r = 0; r < 3; r++) {
      for (var c = 0; c < 3; c++) out.push(Ry[r * 3] * Rx[c] + Ry[r * 3 + 1] * Rx[3 + c] + Ry[r * 3 + 2] * Rx[6 + c]);
    }
    return out;
  }

  // The scene's centre and radius: the cameras' centroid, and the farther of the cameras and the 90th
  // percentile of the points' distances (a few far outliers do not shrink the rest).
  function sceneBounds(cameras, xyz) {
    var centre = [0, 0, 0], n = cameras.length, i;
    if (n) {
      for (i = 0; i < n; i++) centre = add(centre, cameras[i].centre);
      centre = scale(centre, 1 / n);
    } else if (xyz.length) {
      for (i = 0; i < xyz.length; i += 3) centre = add(centre, [xyz[i], xyz[i + 1], xyz[i + 2]]);
      centre = scale(centre, 3 / xyz.length);
    }
    var radius = 0, d = [], step = Math.max(1, Math.floor(xyz.length / 3 / 5000));
    for (i = 0; i < n; i++) radius = Math.max(radius, norm(sub(cameras[i].centre, centre)));
    for (i = 0; i < xyz.length; i += 3 * step) d.push(norm(sub([xyz[i], xyz[i + 1], xyz[i + 2]], centre)));
    d.sort(function (a, b) { return a - b; });
    if (d.length) radius = Math.max(radius, d[Math.floor(0.9 * (d.length - 1))]);
    return {centre: centre, radius: radius || 1};
  }

  root.EDM = {
    decodeBase64: decodeBase64, float32s: float32s, rotate: rotate, rotateBack: rotateBack, sub: sub, add: add,
    scale: scale, dot: dot, cross: cross, norm: norm, unit: unit, bearingToPixel: bearingToPixel,
    pixelToBearing: pixelToBearing, seenFrom: seenFrom, loadedText: loadedText, errorColour: errorColour,
    perspective: perspective, lookAt: lookAt, multiply: multiply, project: project, lookRotation: lookRotation,
    sceneBounds: sceneBounds
  };
  if (typeof module !== "undefined" && module.exports) module.exports = root.EDM;
})(typeof window !== "undefined" ? window : globalThis);
