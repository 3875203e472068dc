// Reading the photos a user picked: their size in stored pixels, and a typical K for that size.
//
// Intrinsics are in pixels of the image *as uploaded* (docs/api.md, `intrinsics`), i.e. as stored in the
// file: the server does not apply EXIF orientation. Browsers do when they decode, so for a JPEG whose EXIF
// orientation swaps the axes (5..8, e.g. a portrait phone photo stored landscape) the decoded size is
// swapped back here.

/** {width, height} in stored pixels, or null when the browser cannot decode the file. */
export async function readPhotoSize(file) {
  let width;
  let height;
  try {
    const bitmap = await createImageBitmap(file);
    width = bitmap.width;
    height = bitmap.height;
    bitmap.close();
  } catch {
    return null;
  }
  const orientation = await jpegOrientation(file);
  if (orientation >= 5 && orientation <= 8) [width, height] = [height, width];
  return { width, height, orientation };
}

/** The EXIF orientation (1..8) of a JPEG, 1 when absent or not a JPEG. Reads only the first 128 KiB. */
export async function jpegOrientation(file) {
  const view = new DataView(await file.slice(0, 128 * 1024).arrayBuffer());
  if (view.byteLength < 4 || view.getUint16(0) !== 0xffd8) return 1;
  let offset = 2;
  while (offset + 4 <= view.byteLength) {
    const marker = view.getUint16(offset);
    const length = view.getUint16(offset + 2);
    if ((marker & 0xff00) !== 0xff00 || marker === 0xffda) return 1; // start of scan: no EXIF before it
    if (marker === 0xffe1 && offset + 10 <= view.byteLength && view.getUint32(offset + 4) === 0x45786966) {
      return tiffOrientation(view, offset + 10, Math.min(view.byteLength, offset + 2 + length));
    }
    offset += 2 + length;
  }
  return 1;
}

function tiffOrientation(view, start, end) {
  if (start + 8 > end) return 1;
  const little = view.getUint16(start) === 0x4949; // "II" little endian, "MM" big endian
  const u16 = (at) => view.getUint16(at, little);
  const u32 = (at) => view.getUint32(at, little);
  const ifd = start + u32(start + 4);
  if (ifd + 2 > end) return 1;
  const entries = u16(ifd);
  for (let i = 0; i < entries; i++) {
    const entry = ifd + 2 + i * 12;
    if (entry + 12 > end) return 1;
    if (u16(entry) === 0x0112) {
      const value = u16(entry + 8);
      return value >= 1 && value <= 8 ? value : 1;
    }
  }
  return 1;
}

/** Pinhole K from the image size and a horizontal field of view; principal point at the image centre. */
export function typicalK(width, height, fovDeg) {
  const f = width / 2 / Math.tan((fovDeg * Math.PI) / 360);
  return { fx: round(f), fy: round(f), cx: round((width - 1) / 2), cy: round((height - 1) / 2) };
}

function round(x) {
  return Math.round(x * 100) / 100;
}
