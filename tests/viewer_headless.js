/* Runs OUT/viewer's scripts under node with a stand-in DOM and a stand-in WebGL that records its draw calls (no
 * browser is available to the tests), opens the first panorama as a click on its name would, and prints JSON:
 * {loaded, status, draws: [[mode, count]] (the first frame), panoDraws (after the click), strip: [{name, x, y}]
 * (the markers on the panorama's 512x256 ERP strip), markers (the labels in its perspective view), title, pano
 * (what the page sets as document.body.dataset.pano)}.
 * Usage: node viewer_headless.js OUT/viewer
 */
"use strict";
const fs = require("fs");
const path = require("path");
const vm = require("vm");

const folder = process.argv[2];
const draws = [];
const calls = {};  // canvas id -> 2d calls [name, args]

function gl() {
  return new Proxy({}, {
    get(_, prop) {
      if (typeof prop === "string" && /^[A-Z_0-9]+$/.test(prop)) return prop;  // constants
      if (prop === "drawArrays") return (mode, first, count) => draws.push([mode, count]);
      if (prop === "getShaderParameter" || prop === "getProgramParameter") return () => true;
      if (prop === "getAttribLocation") return () => 0;
      return () => ({});
    },
  });
}

function context2d(id) {
  calls[id] = [];
  return new Proxy({}, {
    get(_, prop) {
      if (prop === "setTransform" || typeof prop !== "string") return () => {};
      if (prop === "measureText") return (text) => ({width: 7 * text.length});
      return (...args) => calls[id].push([prop, args]);
    },
    set() { return true; },
  });
}

const elements = {};
let context;
function element(id, tag) {
  const e = {
    id, tag, style: {}, dataset: {}, children: [], listeners: {}, textContent: "", checked: true, value: "2",
    width: id === "pano-strip" ? 512 : 300, height: id === "pano-strip" ? 256 : 150, clientWidth: 800, clientHeight: 600,
    addEventListener(type, f) { (this.listeners[type] = this.listeners[type] || []).push(f); },
    appendChild(child) {
      this.children.push(child);
      if (child.tag === "script") {  // load it as the browser would, then its onload
        setTimeout(() => {
          vm.runInContext(fs.readFileSync(path.join(folder, child.src), "utf8"), context);
        }, 0);
      }
    },
    getContext(kind) { return kind === "2d" ? (this.ctx = this.ctx || context2d(id)) : gl(); },
    getBoundingClientRect() { return {left: 0, top: 0}; },
  };
  return e;
}

const document = {
  readyState: "complete",
  body: {dataset: {}},
  head: element("head", "head"),
  getElementById(id) { return (elements[id] = elements[id] || element(id, "div")); },
  createElement(tag) { return element("", tag); },
  addEventListener() {},
};

class Image {
  set src(url) { this._src = url; setTimeout(() => this.onload && this.onload(), 0); }
  get src() { return this._src; }
}

const window = {
  document, Image, atob, devicePixelRatio: 1, location: {hash: ""},
  requestAnimationFrame: (f) => setTimeout(f, 0),
  addEventListener() {},
};
window.window = window;
context = vm.createContext(Object.assign(window, {setTimeout, console, Math, JSON}));
for (const name of ["data.js", "edm_math.js", "viewer.js"]) {
  vm.runInContext(fs.readFileSync(path.join(folder, name), "utf8"), context, {filename: name});
}
const loaded = document.body.dataset.loaded;
const initialDraws = draws.slice();
const first = elements["cameras"].children[0];
first.listeners.click[0]();
setTimeout(() => {
  const strip = [];
  let last = null;
  for (const [name, args] of calls["pano-strip"] || []) {
    if (name === "fillRect") strip.length = 0;  // the strip's last drawing only
    if (name === "arc") last = {x: args[0], y: args[1]};
    if (name === "fillText" && last) { strip.push({name: args[0], x: last.x, y: last.y}); last = null; }
  }
  let markers = [];
  for (const [name, args] of calls["pano-labels"] || []) {
    if (name === "clearRect") markers = [];
    if (name === "fillText") markers.push(args[0]);
  }
  const status = elements["status"].textContent;
  process.stdout.write(JSON.stringify({loaded, status, draws: initialDraws, panoDraws: draws.slice(initialDraws.length), strip, markers,
                                       title: elements["pano-title"].textContent, pano: document.body.dataset.pano}));
}, 200);
