// Reading a PLY (binary little/big endian or ASCII) into typed arrays: every vertex property
// by name (the service's results carry mahf_r2_t10 and the like), the triangles, and the
// per-corner texture coordinates (face property list "texcoord") that PLY loaders skip.

const SIZES = {
  char: 1, uchar: 1, int8: 1, uint8: 1, short: 2, ushort: 2, int16: 2, uint16: 2,
  int: 4, uint: 4, int32: 4, uint32: 4, float: 4, float32: 4, double: 8, float64: 8,
};
const READERS = {
  char: 'getInt8', int8: 'getInt8', uchar: 'getUint8', uint8: 'getUint8',
  short: 'getInt16', int16: 'getInt16', ushort: 'getUint16', uint16: 'getUint16',
  int: 'getInt32', int32: 'getInt32', uint: 'getUint32', uint32: 'getUint32',
  float: 'getFloat32', float32: 'getFloat32', double: 'getFloat64', float64: 'getFloat64',
};

function parseHeader(bytes) {
  const head = new TextDecoder('latin1').decode(bytes.subarray(0, Math.min(bytes.length, 65536)));
  const end = head.search(/end_header\r?\n/);
  if (!head.startsWith('ply') || end < 0) throw new Error('not a PLY file');
  const bodyStart = end + head.slice(end).indexOf('\n') + 1;
  const elements = [];
  let format = null;
  const comments = [];
  for (const line of head.slice(0, end).split(/\r?\n/)) {
    const words = line.trim().split(/\s+/);
    if (words[0] === 'format') format = words[1];
    else if (words[0] === 'element') elements.push({ name: words[1], count: +words[2], properties: [] });
    else if (words[0] === 'property') {
      const element = elements[elements.length - 1];
      if (words[1] === 'list') element.properties.push({ name: words[4], count: words[2], type: words[3] });
      else element.properties.push({ name: words[2], type: words[1] });
    } else if (words[0] === 'comment') comments.push(line.trim().slice(8));
  }
  if (!format) throw new Error('the PLY has no format line');
  return { format, elements, comments, bodyStart };
}

/**
 * Parse a PLY file.
 * @param {ArrayBuffer} buffer
 * @returns {{vertexCount:number, properties:Object<string, Float32Array>,
 *            faces:Uint32Array|null, texcoords:Float32Array|null, edges:Uint32Array|null,
 *            comments:string[]}}
 *   `faces` holds 3 indices a triangle; `texcoords` 6 numbers a triangle (u, v per corner);
 *   `edges` 2 indices an edge (an `edge` element: vertex1, vertex2).
 */
export function parsePly(buffer) {
  const bytes = new Uint8Array(buffer);
  const { format, elements, comments, bodyStart } = parseHeader(bytes);
  const out = { vertexCount: 0, properties: {}, faces: null, texcoords: null, edges: null, comments };
  if (format === 'ascii') {
    const lines = new TextDecoder().decode(bytes.subarray(bodyStart)).split(/\r?\n/)
      .filter((line) => line.trim());
    let at = 0;
    for (const element of elements) {
      const columns = element.properties.map(() => []);
      for (let i = 0; i < element.count; i++) {
        const row = lines[at++].trim().split(/\s+/).map(Number);
        let k = 0;
        element.properties.forEach((property, p) => {
          if (property.count) { const n = row[k++]; columns[p].push(row.slice(k, k + n)); k += n; }
          else columns[p].push(row[k++]);
        });
      }
      store(out, element, columns);
    }
    return out;
  }
  const view = new DataView(buffer, bodyStart);
  const little = format === 'binary_little_endian';
  let offset = 0;
  for (const element of elements) {
    const columns = element.properties.map(() => []);
    for (let i = 0; i < element.count; i++) {
      element.properties.forEach((property, p) => {
        if (property.count) {
          const n = view[READERS[property.count]](offset, little);
          offset += SIZES[property.count];
          const values = new Array(n);
          for (let j = 0; j < n; j++) {
            values[j] = view[READERS[property.type]](offset, little);
            offset += SIZES[property.type];
          }
          columns[p].push(values);
        } else {
          columns[p].push(view[READERS[property.type]](offset, little));
          offset += SIZES[property.type];
        }
      });
    }
    store(out, element, columns);
  }
  return out;
}

function store(out, element, columns) {
  const column = (p) => columns[p];
  if (element.name === 'vertex') {
    out.vertexCount = element.count;
    element.properties.forEach((property, p) => {
      if (!property.count) out.properties[property.name] = Float32Array.from(column(p));
    });
  } else if (element.name === 'edge') {
    const a = element.properties.findIndex((q) => q.name === 'vertex1');
    const b = element.properties.findIndex((q) => q.name === 'vertex2');
    const edges = new Uint32Array(2 * element.count);
    for (let i = 0; i < element.count; i++) { edges[2 * i] = column(a)[i]; edges[2 * i + 1] = column(b)[i]; }
    out.edges = edges;
  } else if (element.name === 'face') {
    const indices = element.properties.findIndex((q) => q.name === 'vertex_indices' || q.name === 'vertex_index');
    const uv = element.properties.findIndex((q) => q.name === 'texcoord');
    const triangles = [];
    const corners = [];
    column(indices).forEach((polygon, f) => {
      for (let j = 1; j + 1 < polygon.length; j++) { // a fan of triangles
        triangles.push(polygon[0], polygon[j], polygon[j + 1]);
        if (uv >= 0) {
          const t = column(uv)[f];
          corners.push(t[0], t[1], t[2 * j], t[2 * j + 1], t[2 * j + 2], t[2 * j + 3]);
        }
      }
    });
    out.faces = Uint32Array.from(triangles);
    if (uv >= 0 && corners.length) out.texcoords = Float32Array.from(corners);
  }
}
