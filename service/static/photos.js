// Reading the photos a user picked: their upright size and, for a JPEG, the K its EXIF gives.
//
// One orientation rule everywhere (docs/api.md, "Orientation"): the server applies the EXIF orientation, and
// intrinsics are in pixels of the *upright* photo, as a person sees it. Browsers apply it too when they
// decode, so the size read here is already upright.
//
// Intrinsics from EXIF (feature "intrinsics from EXIF"): a small parse of the JPEG's APP1 segment, the same
// rule as the server's (plana3r_core/inputs/photo.py, its owner; tests/browser checks that both agree):
// FocalLengthIn35mmFilm on the diagonal, fx = f35 x diagonal / 43.27 mm (10..300 mm), else FocalLength x
// FocalPlaneXResolution (scaled from PixelX/YDimension to this size), principal point at the centre. Other
// formats (HEIC, PNG, WebP) are not parsed here: their fields stay empty and the server reads their EXIF.

export const FULL_FRAME_DIAGONAL_MM = 43.27;
export const F35_RANGE_MM = [10, 300];
const UNIT_MM = { 2: 25.4, 3: 10, 4: 1, 5: 0.001 };

/** {width, height, exif} (upright size; exif: the focal tags or null), or null when undecodable. */
export async function readPhotoSize(file) {
  let width;
  let height;
  try {
    const bitmap = await createImageBitmap(file); // EXIF orientation applied ('from-image')
    width = bitmap.width;
    height = bitmap.height;
    bitmap.close();
  } catch {
    return null;
  }
  let exif = null;
  try {
    exif = await jpegExif(file);
  } catch {
    exif = null; // a damaged EXIF block: no prefill, the server decides
  }
  return { width, height, exif };
}

/** The EXIF tags of a JPEG that K is made of ({orientation, f35, focal, fpxres, fpunit, pixelX, pixelY}), or
 * null when absent or not a JPEG. Reads only the first 128 KiB. */
export async function jpegExif(file) {
  const view = new DataView(await file.slice(0, 128 * 1024).arrayBuffer());
  if (view.byteLength < 4 || view.getUint16(0) !== 0xffd8) return null;
  let offset = 2;
  while (offset + 4 <= view.byteLength) {
    const marker = view.getUint16(offset);
    const length = view.getUint16(offset + 2);
    if ((marker & 0xff00) !== 0xff00 || marker === 0xffda) return null; // start of scan: no EXIF before it
    if (marker === 0xffe1 && offset + 10 <= view.byteLength && view.getUint32(offset + 4) === 0x45786966) {
      return tiffTags(view, offset + 10, Math.min(view.byteLength, offset + 2 + length));
    }
    offset += 2 + length;
  }
  return null;
}

function tiffTags(view, start, end) {
  if (start + 8 > end) return null;
  const little = view.getUint16(start) === 0x4949; // "II" little endian, "MM" big endian
  const u16 = (at) => view.getUint16(at, little);
  const u32 = (at) => view.getUint32(at, little);
  const readIfd = (ifd) => {
    const tags = {};
    if (ifd + 2 > end) return tags;
    const entries = u16(ifd);
    for (let i = 0; i < entries; i++) {
      const entry = ifd + 2 + i * 12;
      if (entry + 12 > end) break;
      const type = u16(entry + 2);
      if (type === 3) tags[u16(entry)] = u16(entry + 8); // SHORT
      else if (type === 4) tags[u16(entry)] = u32(entry + 8); // LONG
      else if (type === 5) {
        // RATIONAL: 8 bytes at an offset from the TIFF header
        const at = start + u32(entry + 8);
        if (at + 8 <= end && u32(at + 4) !== 0) tags[u16(entry)] = u32(at) / u32(at + 4);
      }
    }
    return tags;
  };
  const ifd0 = readIfd(start + u32(start + 4));
  const sub = ifd0[0x8769] ? readIfd(start + ifd0[0x8769]) : {};
  const o = ifd0[0x0112];
  return {
    orientation: o >= 1 && o <= 8 ? o : 1,
    f35: sub[0xa405],
    focal: sub[0x920a],
    fpxres: sub[0xa20e],
    fpunit: sub[0xa210] ?? 2,
    pixelX: sub[0xa002],
    pixelY: sub[0xa003],
  };
}

/** {K, how} from the EXIF tags for an upright width x height photo, or null (the server decides). */
export function exifK(width, height, exif) {
  if (!exif || !width || !height) return null;
  const diag = Math.hypot(width, height);
  const inRange = (f35) => f35 >= F35_RANGE_MM[0] && f35 <= F35_RANGE_MM[1];
  let f = null;
  let how = '';
  if (exif.f35 > 0 && inRange(exif.f35)) {
    f = (exif.f35 * diag) / FULL_FRAME_DIAGONAL_MM;
    how = `EXIF: ${exif.f35} mm (35 mm equivalent)`;
  } else if (exif.focal > 0 && exif.fpxres > 0 && UNIT_MM[exif.fpunit]) {
    f = (exif.focal * exif.fpxres) / UNIT_MM[exif.fpunit];
    if (exif.pixelX > 0 && exif.pixelY > 0) f *= Math.max(width, height) / Math.max(exif.pixelX, exif.pixelY);
    if (!inRange((f * FULL_FRAME_DIAGONAL_MM) / diag)) f = null;
    how = `EXIF: ${round(exif.focal)} mm focal length`;
  }
  if (!f) return null;
  return { K: { fx: round(f), fy: round(f), cx: round((width - 1) / 2), cy: round((height - 1) / 2) }, how };
}

/** Pinhole K from the image size and a horizontal field of view; principal point at the image centre. */
export function typicalK(width, height, fovDeg) {
  const f = width / 2 / Math.tan((fovDeg * Math.PI) / 360);
  return { fx: round(f), fy: round(f), cx: round((width - 1) / 2), cy: round((height - 1) / 2) };
}

function round(x) {
  return Math.round(x * 100) / 100;
}
