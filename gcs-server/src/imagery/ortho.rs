//! Orthophotos: a GeoTIFF (the output of a mapping flight, OpenDroneMap's
//! `odm_orthophoto.tif` for example) read, reprojected to web-mercator
//! tiles and kept in the store, served like the cached source tiles.
//!
//! Georeferencing comes from the GeoTIFF tags: `ModelTiepoint` with
//! `ModelPixelScale` (or a `ModelTransformation` without rotation), and the
//! CRS from the GeoKeys: EPSG:4326 (WGS 84 latitude/longitude) and the WGS
//! 84 UTM zones (EPSG:326xx north, 327xx south). Any other CRS is refused
//! with what to do (reproject with `gdalwarp -t_srs EPSG:4326`), never
//! drawn in the wrong place.
//!
//! Rendering: the deepest zoom is the one whose pixels are nearest the
//! photo's in size; each of its tiles is sampled from the photo
//! (bilinear, with the exact projection at every 16th pixel and linear in
//! between, far below a pixel of error at tile scale), and each wider zoom
//! is made from the one below by averaging 2x2 pixels, down to the zoom
//! where the photo fits in a tile or two. Tiles with nothing on them are
//! not stored.

use std::collections::BTreeMap;
use std::io::Cursor;

use rusqlite::{params, Connection};

use thiserror::Error;
use tiff::decoder::{Decoder, DecodingResult};
use tiff::tags::Tag;
use tiff::ColorType;

use super::tiles::{self, BBox, Tile, TileKey};

#[derive(Debug, Error)]
pub enum OrthoError {
    #[error("not a readable TIFF: {0}")]
    Tiff(String),
    #[error("the TIFF has no georeference: {0}")]
    NoGeoref(String),
    #[error("{0}")]
    Crs(String),
    #[error("{0}")]
    Unsupported(String),
}

impl From<tiff::TiffError> for OrthoError {
    fn from(e: tiff::TiffError) -> Self {
        OrthoError::Tiff(e.to_string())
    }
}

/// The deepest zoom an orthophoto is cut to (some 2 cm per pixel).
pub const MAX_ZOOM: u8 = 23;

/// Largest orthophoto, pixels (a 20000x20000 mosaic).
pub const MAX_PIXELS: u64 = 400_000_000;

/// The coordinate reference systems read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Crs {
    Wgs84,
    /// A WGS 84 UTM zone; `north`: EPSG:326xx, else 327xx.
    Utm {
        zone: u8,
        north: bool,
    },
}

impl Crs {
    pub fn epsg(&self) -> u32 {
        match *self {
            Crs::Wgs84 => 4326,
            Crs::Utm { zone, north: true } => 32600 + u32::from(zone),
            Crs::Utm { zone, north: false } => 32700 + u32::from(zone),
        }
    }

    /// Map coordinates (x, y) of a latitude and longitude.
    fn forward(&self, lat: f64, lon: f64) -> (f64, f64) {
        match *self {
            Crs::Wgs84 => (lon, lat),
            Crs::Utm { zone, north } => {
                let (e, n) = utm_forward(lat, lon, zone);
                (e, if north { n } else { n + 10_000_000.0 })
            }
        }
    }

    /// Latitude and longitude of map coordinates.
    fn inverse(&self, x: f64, y: f64) -> (f64, f64) {
        match *self {
            Crs::Wgs84 => (y, x),
            Crs::Utm { zone, north } => {
                utm_inverse(x, if north { y } else { y - 10_000_000.0 }, zone)
            }
        }
    }
}

// WGS 84 and UTM's scale on the central meridian.
const A: f64 = 6_378_137.0;
const F: f64 = 1.0 / 298.257_223_563;
const K0: f64 = 0.9996;

/// Easting and northing (without the southern false northing) of a point
/// in a UTM zone: the Krüger series to the fourth order (Karney 2011's
/// form), sub-millimetre within a zone and well beyond its edges.
pub fn utm_forward(lat_deg: f64, lon_deg: f64, zone: u8) -> (f64, f64) {
    let n = F / (2.0 - F);
    let a_ = A / (1.0 + n) * (1.0 + n * n / 4.0 + n.powi(4) / 64.0);
    let alpha = [
        n / 2.0 - 2.0 * n * n / 3.0 + 5.0 * n.powi(3) / 16.0 + 41.0 * n.powi(4) / 180.0,
        13.0 * n * n / 48.0 - 3.0 * n.powi(3) / 5.0 + 557.0 * n.powi(4) / 1440.0,
        61.0 * n.powi(3) / 240.0 - 103.0 * n.powi(4) / 140.0,
        49561.0 * n.powi(4) / 161280.0,
    ];
    let lon0 = f64::from(zone) * 6.0 - 183.0;
    let phi = lat_deg.to_radians();
    let lam = (lon_deg - lon0).to_radians();
    let e = (F * (2.0 - F)).sqrt();
    let t = (phi.sin().atanh() - e * (e * phi.sin()).atanh()).sinh();
    let xi = t.atan2(lam.cos());
    let eta = (lam.sin() / (1.0 + t * t).sqrt()).atanh();
    let (mut x, mut y) = (eta, xi);
    for (j, a) in alpha.iter().enumerate() {
        let k = 2.0 * (j as f64 + 1.0);
        x += a * (k * xi).cos() * (k * eta).sinh();
        y += a * (k * xi).sin() * (k * eta).cosh();
    }
    (500_000.0 + K0 * a_ * x, K0 * a_ * y)
}

/// Latitude and longitude of an easting and northing (without the
/// southern false northing) in a UTM zone: the inverse series.
pub fn utm_inverse(easting: f64, northing: f64, zone: u8) -> (f64, f64) {
    let n = F / (2.0 - F);
    let a_ = A / (1.0 + n) * (1.0 + n * n / 4.0 + n.powi(4) / 64.0);
    let beta = [
        n / 2.0 - 2.0 * n * n / 3.0 + 37.0 * n.powi(3) / 96.0 - n.powi(4) / 360.0,
        n * n / 48.0 + n.powi(3) / 15.0 - 437.0 * n.powi(4) / 1440.0,
        17.0 * n.powi(3) / 480.0 - 37.0 * n.powi(4) / 840.0,
        4397.0 * n.powi(4) / 161280.0,
    ];
    let delta = [
        2.0 * n - 2.0 * n * n / 3.0 - 2.0 * n.powi(3) + 116.0 * n.powi(4) / 45.0,
        7.0 * n * n / 3.0 - 8.0 * n.powi(3) / 5.0 - 227.0 * n.powi(4) / 45.0,
        56.0 * n.powi(3) / 15.0 - 136.0 * n.powi(4) / 35.0,
        4279.0 * n.powi(4) / 630.0,
    ];
    let xi = northing / (K0 * a_);
    let eta = (easting - 500_000.0) / (K0 * a_);
    let (mut xi1, mut eta1) = (xi, eta);
    for (j, b) in beta.iter().enumerate() {
        let k = 2.0 * (j as f64 + 1.0);
        xi1 -= b * (k * xi).sin() * (k * eta).cosh();
        eta1 -= b * (k * xi).cos() * (k * eta).sinh();
    }
    let chi = (xi1.sin() / eta1.cosh()).asin();
    let mut phi = chi;
    for (j, d) in delta.iter().enumerate() {
        phi += d * (2.0 * (j as f64 + 1.0) * chi).sin();
    }
    let lon0 = f64::from(zone) * 6.0 - 183.0;
    let lam = eta1.sinh().atan2(xi1.cos());
    (phi.to_degrees(), lon0 + lam.to_degrees())
}

/// Where the photo's pixels are: map x and y of pixel (col, row)'s
/// top-left corner is `x0 + col * sx`, `y0 - row * sy`.
#[derive(Debug, Clone, Copy)]
pub struct Georef {
    pub crs: Crs,
    pub x0: f64,
    pub y0: f64,
    pub sx: f64,
    pub sy: f64,
}

/// A decoded photo: RGBA, row-major.
pub struct Photo {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
    pub georef: Georef,
}

/// The GeoKeys of a GeoKeyDirectory (inline SHORT values only: the ones
/// that name a CRS are).
fn geokeys(dir: &[u16]) -> BTreeMap<u16, u16> {
    let mut keys = BTreeMap::new();
    if dir.len() < 4 {
        return keys;
    }
    let count = usize::from(dir[3]);
    for k in dir[4..].chunks_exact(4).take(count) {
        if k[1] == 0 && k[2] == 1 {
            keys.insert(k[0], k[3]);
        }
    }
    keys
}

const GT_MODEL_TYPE: u16 = 1024;
const GT_RASTER_TYPE: u16 = 1025;
const GEOGRAPHIC_TYPE: u16 = 2048;
const PROJECTED_CS_TYPE: u16 = 3072;
const USER_DEFINED: u16 = 32767;

fn crs_of(keys: &BTreeMap<u16, u16>) -> Result<Crs, OrthoError> {
    let redo = "reproject it first, e.g. `gdalwarp -t_srs EPSG:4326 in.tif out.tif`";
    if let Some(&p) = keys.get(&PROJECTED_CS_TYPE) {
        return match p {
            32601..=32660 => Ok(Crs::Utm {
                zone: (p - 32600) as u8,
                north: true,
            }),
            32701..=32760 => Ok(Crs::Utm {
                zone: (p - 32700) as u8,
                north: false,
            }),
            USER_DEFINED => Err(OrthoError::Crs(format!(
                "the orthophoto's projection is user-defined: only EPSG:4326 and the WGS 84 UTM \
                 zones (EPSG:32601-32660, 32701-32760) are read; {redo}"
            ))),
            other => Err(OrthoError::Crs(format!(
                "the orthophoto is in EPSG:{other}: only EPSG:4326 and the WGS 84 UTM zones \
                 (EPSG:32601-32660, 32701-32760) are read; {redo}"
            ))),
        };
    }
    match (
        keys.get(&GT_MODEL_TYPE).copied(),
        keys.get(&GEOGRAPHIC_TYPE).copied(),
    ) {
        (Some(2) | None, Some(4326)) => Ok(Crs::Wgs84),
        (_, Some(g)) if g != USER_DEFINED => Err(OrthoError::Crs(format!(
            "the orthophoto is in the geographic CRS EPSG:{g}: only EPSG:4326 (WGS 84) and the \
             WGS 84 UTM zones are read; {redo}"
        ))),
        _ => Err(OrthoError::Crs(format!(
            "the orthophoto's GeoKeys name no EPSG code this server reads (EPSG:4326 or a WGS 84 \
             UTM zone); {redo}"
        ))),
    }
}

/// Reads a GeoTIFF: pixels as RGBA and where they are.
pub fn read(bytes: &[u8]) -> Result<Photo, OrthoError> {
    let mut d = Decoder::new(Cursor::new(bytes))?;
    let (width, height) = d.dimensions()?;
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(OrthoError::Unsupported(format!(
            "the orthophoto is {width}x{height} px: expected at least 1x1 and at most {} Mpx",
            MAX_PIXELS / 1_000_000
        )));
    }
    let dir = d
        .find_tag(Tag::GeoKeyDirectoryTag)?
        .ok_or_else(|| {
            OrthoError::NoGeoref(
                "no GeoKeyDirectory tag (is it a plain TIFF, not a GeoTIFF?)".into(),
            )
        })?
        .into_u16_vec()?;
    let keys = geokeys(&dir);
    let crs = crs_of(&keys)?;
    let f64s = |d: &mut Decoder<Cursor<&[u8]>>, t: Tag| -> Result<Option<Vec<f64>>, OrthoError> {
        Ok(match d.find_tag(t)? {
            Some(v) => Some(v.into_f64_vec()?),
            None => None,
        })
    };
    let scale = f64s(&mut d, Tag::ModelPixelScaleTag)?;
    let tie = f64s(&mut d, Tag::ModelTiepointTag)?;
    let transform = f64s(&mut d, Tag::ModelTransformationTag)?;
    let (mut x0, mut y0, sx, sy) = match (scale, tie, transform) {
        (Some(s), Some(t), _) if s.len() >= 2 && t.len() >= 6 => {
            (t[3] - t[0] * s[0], t[4] + t[1] * s[1], s[0], s[1])
        }
        (_, _, Some(m)) if m.len() >= 16 => {
            if m[1] != 0.0 || m[4] != 0.0 {
                return Err(OrthoError::Unsupported(
                    "the orthophoto is rotated (ModelTransformation with rotation terms): \
                     warp it north-up first"
                        .into(),
                ));
            }
            (m[3], m[7], m[0], -m[5])
        }
        _ => {
            return Err(OrthoError::NoGeoref(
                "neither ModelTiepoint with ModelPixelScale nor ModelTransformation".into(),
            ))
        }
    };
    if !(sx.is_finite()
        && sy.is_finite()
        && sx > 0.0
        && sy > 0.0
        && x0.is_finite()
        && y0.is_finite())
    {
        return Err(OrthoError::NoGeoref(format!(
            "pixel scale ({sx}, {sy}) or tie point ({x0}, {y0}) is not usable"
        )));
    }
    // PixelIsPoint: the tie point is the first pixel's centre.
    if keys.get(&GT_RASTER_TYPE) == Some(&2) {
        x0 -= sx / 2.0;
        y0 += sy / 2.0;
    }
    let georef = Georef {
        crs,
        x0,
        y0,
        sx,
        sy,
    };
    let color = d.colortype()?;
    let channels = match color {
        ColorType::Gray(_) => 1,
        ColorType::GrayA(_) => 2,
        ColorType::RGB(_) => 3,
        ColorType::RGBA(_) => 4,
        other => {
            return Err(OrthoError::Unsupported(format!(
                "the orthophoto's pixels are {other:?}: expected grey or RGB, with or without alpha"
            )))
        }
    };
    let samples: Vec<u8> = match d.read_image()? {
        DecodingResult::U8(v) => v,
        // 16-bit photos keep their top byte.
        DecodingResult::U16(v) => v.into_iter().map(|s| (s >> 8) as u8).collect(),
        _ => {
            return Err(OrthoError::Unsupported(
                "the orthophoto's samples are not 8 or 16-bit integers".into(),
            ))
        }
    };
    let n = width as usize * height as usize;
    if samples.len() < n * channels {
        return Err(OrthoError::Tiff(format!(
            "{} samples for {width}x{height} px of {channels} channels",
            samples.len()
        )));
    }
    let rgba = match channels {
        4 => {
            let mut s = samples;
            s.truncate(n * 4);
            s
        }
        _ => {
            let mut out = Vec::with_capacity(n * 4);
            for p in samples.chunks_exact(channels).take(n) {
                let px = match channels {
                    1 => [p[0], p[0], p[0], 255],
                    2 => [p[0], p[0], p[0], p[1]],
                    _ => [p[0], p[1], p[2], 255],
                };
                out.extend_from_slice(&px);
            }
            out
        }
    };
    Ok(Photo {
        width,
        height,
        rgba,
        georef,
    })
}

/// An orthophoto cut into tiles.
pub struct Rendered {
    pub crs: Crs,
    pub width: u32,
    pub height: u32,
    pub bbox: BBox,
    pub min_zoom: u8,
    pub max_zoom: u8,
    pub tiles: Vec<(TileKey, Vec<u8>)>,
}

const TILE: usize = 256;
/// Exact projection every this many pixels of a tile; linear between.
const STEP: usize = 16;

impl Photo {
    /// The photo's outline in latitude and longitude (its edges sampled,
    /// since a UTM rectangle is not one in latitude and longitude).
    pub fn bbox(&self) -> BBox {
        let g = &self.georef;
        let mut b = BBox::empty();
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        for i in 0..=16 {
            let t = f64::from(i) / 16.0;
            for (c, r) in [(t * w, 0.0), (t * w, h), (0.0, t * h), (w, t * h)] {
                let (lat, lon) = g.crs.inverse(g.x0 + c * g.sx, g.y0 - r * g.sy);
                b.add(lat, lon);
            }
        }
        b
    }

    /// Ground size of a pixel, metres (the finer of its two sides).
    fn gsd_m(&self, lat: f64) -> f64 {
        let g = &self.georef;
        match g.crs {
            Crs::Utm { .. } => g.sx.min(g.sy),
            Crs::Wgs84 => (g.sy * 111_320.0).min(g.sx * 111_320.0 * lat.to_radians().cos()),
        }
    }

    /// RGBA at fractional pixel (col, row) of pixel centres, bilinear;
    /// transparent outside.
    fn sample(&self, c: f64, r: f64) -> [u8; 4] {
        let (w, h) = (self.width as i64, self.height as i64);
        // Outside the photo: nothing (within it, the edge pixels repeat
        // rather than blend with nothing).
        if !(c >= 0.0 && r >= 0.0 && c < w as f64 && r < h as f64) {
            return [0; 4];
        }
        let (fc, fr) = (c - 0.5, r - 0.5);
        let (c0, r0) = (fc.floor() as i64, fr.floor() as i64);
        let (tc, tr) = ((fc - c0 as f64) as f32, (fr - r0 as f64) as f32);
        let px = |cc: i64, rr: i64| -> [f32; 4] {
            let cc = cc.clamp(0, w - 1) as usize;
            let rr = rr.clamp(0, h - 1) as usize;
            let i = (rr * self.width as usize + cc) * 4;
            let p = &self.rgba[i..i + 4];
            [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32]
        };
        let (a, b, cq, d) = (
            px(c0, r0),
            px(c0 + 1, r0),
            px(c0, r0 + 1),
            px(c0 + 1, r0 + 1),
        );
        let mut out = [0u8; 4];
        for k in 0..4 {
            let top = a[k] + (b[k] - a[k]) * tc;
            let bot = cq[k] + (d[k] - cq[k]) * tc;
            out[k] = (top + (bot - top) * tr).round().clamp(0.0, 255.0) as u8;
        }
        out
    }

    /// One tile at the deepest zoom, RGBA; `None` when nothing is on it.
    fn render_tile(&self, k: TileKey) -> Option<Vec<u8>> {
        let g = &self.georef;
        let nodes = TILE / STEP + 1;
        // Photo pixel coordinates at every STEP-th tile pixel.
        let mut grid = vec![(0.0f64, 0.0f64); nodes * nodes];
        for j in 0..nodes {
            for i in 0..nodes {
                // At tile pixel centres.
                let (lat, lon) = tiles::from_tile(
                    f64::from(k.x) + ((i * STEP) as f64 + 0.5) / TILE as f64,
                    f64::from(k.y) + ((j * STEP) as f64 + 0.5) / TILE as f64,
                    k.z,
                );
                let (x, y) = g.crs.forward(lat, lon);
                grid[j * nodes + i] = ((x - g.x0) / g.sx, (g.y0 - y) / g.sy);
            }
        }
        let mut out = vec![0u8; TILE * TILE * 4];
        let mut any = false;
        for py in 0..TILE {
            let (j, fy) = (py / STEP, (py % STEP) as f64 / STEP as f64);
            for px in 0..TILE {
                let (i, fx) = (px / STEP, (px % STEP) as f64 / STEP as f64);
                let lerp = |a: (f64, f64), b: (f64, f64), t: f64| {
                    (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
                };
                let top = lerp(grid[j * nodes + i], grid[j * nodes + i + 1], fx);
                let bot = lerp(grid[(j + 1) * nodes + i], grid[(j + 1) * nodes + i + 1], fx);
                let (c, r) = lerp(top, bot, fy);
                let p = self.sample(c, r);
                if p[3] != 0 {
                    any = true;
                    let o = (py * TILE + px) * 4;
                    out[o..o + 4].copy_from_slice(&p);
                }
            }
        }
        any.then_some(out)
    }

    /// The tiles of every zoom, PNG-encoded.
    pub fn render(&self) -> Result<Rendered, OrthoError> {
        let bbox = self.bbox();
        if !(bbox.south >= -tiles::MAX_LAT
            && bbox.north <= tiles::MAX_LAT
            && bbox.west >= -180.0
            && bbox.east <= 180.0)
        {
            return Err(OrthoError::NoGeoref(format!(
                "the orthophoto's outline ({:.6}, {:.6}) to ({:.6}, {:.6}) is off the map: \
                 is the CRS right?",
                bbox.south, bbox.west, bbox.north, bbox.east
            )));
        }
        let lat = (bbox.south + bbox.north) / 2.0;
        // Web mercator's ground pixel at zoom z: 156543.03 m cos(lat) / 2^z.
        let equator = 2.0 * std::f64::consts::PI * A / TILE as f64;
        let want = equator * lat.to_radians().cos() / self.gsd_m(lat);
        // The nearest zoom (in scale): its pixels within a factor of 1.4
        // of the photo's; finer would only make more tiles of the same.
        let max_zoom = (want.log2().round().max(0.0) as u8).min(MAX_ZOOM);
        // Down to where the photo spans at most 2x2 tiles, six zooms at most.
        let mut min_zoom = max_zoom;
        while min_zoom > 0 && max_zoom - min_zoom < 6 {
            let ((x0, x1), (y0, y1)) = tiles::tile_range(&bbox, min_zoom);
            if x1 - x0 < 2 && y1 - y0 < 2 {
                break;
            }
            min_zoom -= 1;
        }
        let mut level: BTreeMap<(u32, u32), Vec<u8>> = BTreeMap::new();
        let ((x0, x1), (y0, y1)) = tiles::tile_range(&bbox, max_zoom);
        let tile_count = u64::from(x1 - x0 + 1) * u64::from(y1 - y0 + 1);
        if tile_count > 200_000 {
            return Err(OrthoError::Unsupported(format!(
                "the orthophoto would make {tile_count} tiles at zoom {max_zoom}: too many"
            )));
        }
        for x in x0..=x1 {
            for y in y0..=y1 {
                let k = TileKey { z: max_zoom, x, y };
                if let Some(t) = self.render_tile(k) {
                    level.insert((x, y), t);
                }
            }
        }
        let mut out = Vec::new();
        let mut z = max_zoom;
        loop {
            for (&(x, y), rgba) in &level {
                out.push((TileKey { z, x, y }, encode_png(rgba)?));
            }
            if z == min_zoom {
                break;
            }
            level = halve(&level);
            z -= 1;
        }
        Ok(Rendered {
            crs: self.georef.crs,
            width: self.width,
            height: self.height,
            bbox,
            min_zoom,
            max_zoom,
            tiles: out,
        })
    }
}

/// The zoom above: each tile from its four children, 2x2 pixels averaged
/// (weighted by alpha, so that the photo's edge does not darken).
fn halve(level: &BTreeMap<(u32, u32), Vec<u8>>) -> BTreeMap<(u32, u32), Vec<u8>> {
    let mut parents: BTreeMap<(u32, u32), Vec<u8>> = BTreeMap::new();
    for (&(x, y), child) in level {
        let parent = parents
            .entry((x / 2, y / 2))
            .or_insert_with(|| vec![0u8; TILE * TILE * 4]);
        let (ox, oy) = ((x % 2) as usize * TILE / 2, (y % 2) as usize * TILE / 2);
        for py in 0..TILE / 2 {
            for px in 0..TILE / 2 {
                let mut sum = [0u32; 4];
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let i = ((2 * py + dy) * TILE + 2 * px + dx) * 4;
                    let a = u32::from(child[i + 3]);
                    for k in 0..3 {
                        sum[k] += u32::from(child[i + k]) * a;
                    }
                    sum[3] += a;
                }
                let o = ((oy + py) * TILE + ox + px) * 4;
                // Fully transparent children leave the parent pixel so.
                for k in 0..3 {
                    if let Some(v) = sum[k].checked_div(sum[3]) {
                        parent[o + k] = v as u8;
                    }
                }
                parent[o + 3] = (sum[3] / 4) as u8;
            }
        }
    }
    parents
}

fn encode_png(rgba: &[u8]) -> Result<Vec<u8>, OrthoError> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(
        rgba,
        TILE as u32,
        TILE as u32,
        image::ExtendedColorType::Rgba8,
    )
    .map_err(|e| OrthoError::Tiff(format!("encoding a tile: {e}")))?;
    Ok(out)
}

/// Reads and renders a GeoTIFF.
pub fn render(bytes: &[u8]) -> Result<Rendered, OrthoError> {
    read(bytes)?.render()
}

/// The cache's `source` column for an orthophoto.
pub fn source_key(id: i64) -> String {
    format!("ortho:{id}")
}

/// An orthophoto as the API lists it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Orthophoto {
    pub id: i64,
    pub name: String,
    /// The GeoTIFF's CRS, `EPSG:<code>`.
    pub crs: String,
    pub width_px: i64,
    pub height_px: i64,
    /// WGS84 degrees.
    pub bounds: Bounds,
    pub min_zoom: i64,
    pub max_zoom: i64,
    /// Its tiles' URL template.
    pub tiles: String,
}

/// A WGS84 box, degrees.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Bounds {
    pub west: f64,
    pub south: f64,
    pub east: f64,
    pub north: f64,
}

fn meta(
    id: i64,
    name: &str,
    crs: &str,
    w: i64,
    h: i64,
    b: [f64; 4],
    zooms: (i64, i64),
) -> Orthophoto {
    Orthophoto {
        id,
        name: name.to_string(),
        crs: crs.to_string(),
        width_px: w,
        height_px: h,
        bounds: Bounds {
            west: b[0],
            south: b[1],
            east: b[2],
            north: b[3],
        },
        min_zoom: zooms.0,
        max_zoom: zooms.1,
        tiles: format!("/api/imagery/orthophotos/{id}/tiles/{{z}}/{{x}}/{{y}}"),
    }
}

/// Stores a rendered orthophoto and its tiles in one transaction.
pub fn store(
    db: &mut Connection,
    name: &str,
    who: &str,
    r: &Rendered,
) -> rusqlite::Result<Orthophoto> {
    let crs = format!("EPSG:{}", r.crs.epsg());
    let tx = db.transaction()?;
    tx.execute(
        "INSERT INTO orthophotos (name, crs, width_px, height_px, west, south, east, north,
             min_zoom, max_zoom, created_by, created_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
        params![
            name,
            crs,
            r.width,
            r.height,
            r.bbox.west,
            r.bbox.south,
            r.bbox.east,
            r.bbox.north,
            r.min_zoom,
            r.max_zoom,
            who,
            crate::store::now()
        ],
    )?;
    let id = tx.last_insert_rowid();
    let source = source_key(id);
    for (k, png) in &r.tiles {
        tiles::put(
            &tx,
            &source,
            *k,
            &Tile {
                content_type: "image/png",
                data: png.clone(),
            },
        )?;
    }
    tx.commit()?;
    Ok(meta(
        id,
        name,
        &crs,
        i64::from(r.width),
        i64::from(r.height),
        [r.bbox.west, r.bbox.south, r.bbox.east, r.bbox.north],
        (i64::from(r.min_zoom), i64::from(r.max_zoom)),
    ))
}

/// The orthophotos, newest first.
pub fn list(db: &Connection) -> rusqlite::Result<Vec<Orthophoto>> {
    let mut st = db.prepare(
        "SELECT id, name, crs, width_px, height_px, west, south, east, north, min_zoom, max_zoom
         FROM orthophotos ORDER BY id DESC",
    )?;
    let rows = st.query_map([], |r| {
        Ok(meta(
            r.get(0)?,
            &r.get::<_, String>(1)?,
            &r.get::<_, String>(2)?,
            r.get(3)?,
            r.get(4)?,
            [r.get(5)?, r.get(6)?, r.get(7)?, r.get(8)?],
            (r.get(9)?, r.get(10)?),
        ))
    })?;
    rows.collect()
}

/// Deletes an orthophoto and its tiles; whether it existed.
pub fn delete(db: &mut Connection, id: i64) -> rusqlite::Result<bool> {
    let tx = db.transaction()?;
    tx.execute(
        "DELETE FROM tiles WHERE source = ?1",
        params![source_key(id)],
    )?;
    let n = tx.execute("DELETE FROM orthophotos WHERE id = ?1", params![id])?;
    tx.commit()?;
    Ok(n > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utm_matches_known_points_and_round_trips() {
        // On the central meridian of zone 32 (9 E) at 45 N: the meridian
        // arc times k0.
        let (e, n) = utm_forward(45.0, 9.0, 32);
        assert!((e - 500_000.0).abs() < 1e-6, "{e}");
        assert!((n - 4_982_950.400).abs() < 0.01, "{n}");
        // The equator on a central meridian is (500000, 0).
        let (e, n) = utm_forward(0.0, 3.0, 31);
        assert!((e - 500_000.0).abs() < 1e-6 && n.abs() < 1e-6);
        for (lat, lon, zone) in [(45.5, 9.2, 32), (-33.9, 18.4, 34), (60.1, 5.0, 31)] {
            let (e, n) = utm_forward(lat, lon, zone);
            let (la, lo) = utm_inverse(e, n, zone);
            assert!(
                (la - lat).abs() < 1e-9 && (lo - lon).abs() < 1e-9,
                "{la} {lo}"
            );
        }
    }

    #[test]
    fn geokeys_name_the_crs_or_a_clear_error() {
        let dir = |keys: &[(u16, u16)]| {
            let mut d = vec![1, 1, 0, keys.len() as u16];
            for &(k, v) in keys {
                d.extend_from_slice(&[k, 0, 1, v]);
            }
            geokeys(&d)
        };
        assert_eq!(
            crs_of(&dir(&[(1024, 2), (2048, 4326)])).unwrap(),
            Crs::Wgs84
        );
        assert_eq!(
            crs_of(&dir(&[(1024, 1), (3072, 32633)])).unwrap(),
            Crs::Utm {
                zone: 33,
                north: true
            }
        );
        assert_eq!(
            crs_of(&dir(&[(1024, 1), (3072, 32734)])).unwrap(),
            Crs::Utm {
                zone: 34,
                north: false
            }
        );
        let e = crs_of(&dir(&[(1024, 1), (3072, 3857)])).unwrap_err();
        assert!(e.to_string().contains("EPSG:3857"), "{e}");
        let e = crs_of(&dir(&[(1024, 2), (2048, 4258)])).unwrap_err();
        assert!(e.to_string().contains("EPSG:4258"), "{e}");
        assert!(crs_of(&dir(&[])).is_err());
    }
}
