//! CAMERA.toml: the camera, its noise, the trusted model's free list, a ground test's site
//! and the effects it carries; read with errors naming line and field, written back in place.
//!
//! Required: `width`, `height`, `f_px`, `x0_px`, `y0_px`. Optional: `model`
//! (`pinhole | radial3 | brown`, default `radial3`), `fy_px` (non-square pixels), `pixel_pitch_um`,
//! `noise_px` (centroid noise, 1-sigma per axis), `t_ref_c`, the distortion coefficients
//! `k1 k2 k3 p1 p2 s1 s2` (pixel units), and descriptive `name`/`description`. For the
//! diagnosis: `free` (the parameters the trusted model calibrates, a list of names such as
//! `["f_px", "x0_px", "y0_px", "k1"]`; default: all the model has) and the site of a ground test,
//! `site_lat_deg` with `site_lon_deg` (then `time_s` in OBS.csv is seconds since J2000.0 UT1).
//! Unknown keys are reported back (the CLI prints them as warnings), so typos do not pass
//! silently. The effects a camera carries (`starcal diagnose --write-camera`) are an `[effects]`
//! table of reference values with a sub-table per effect (see `parse_effects`); in them an unknown
//! effect or parameter is an error, not a warning.

use super::spanned::{finite, line_of, parse, Number};
use super::{input_err, param_from_name, read_text_file};
use crate::error::short;
use crate::{Camera, Error, Model, Param};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::string::{String, ToString};
use std::vec::Vec;
use toml::Spanned;

/// A parsed camera file.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFile {
    /// The camera.
    pub camera: Camera,
    /// Centroid noise, pixels (1-sigma per axis), if given.
    pub noise_px: Option<f64>,
    /// Pixel pitch, micrometres, if given.
    pub pixel_pitch_um: Option<f64>,
    /// Reference temperature, °C, if given.
    pub t_ref_c: Option<f64>,
    /// The trusted model's free parameters, if listed.
    pub free: Option<Vec<Param>>,
    /// Site of a ground test (latitude, east longitude; degrees), if given.
    pub site_deg: Option<(f64, f64)>,
    /// Effects the camera carries (`[effects]` tables written by `starcal diagnose
    /// --write-camera`), if any.
    pub effects: Option<crate::diagnose::carried::Carried>,
    /// Keys that starcal does not know (probably typos).
    pub unknown_keys: Vec<String>,
}

/// Reads a CAMERA.toml file.
pub fn read_camera(path: &std::path::Path) -> Result<CameraFile, Error> {
    parse_camera(&read_text_file(path)?, &path.display().to_string())
}

/// A camera file as written: every key starcal reads, each value with its place in the text
/// (the others are listed as unknown keys; `[effects]` is read by [`parse_effects`]).
#[derive(Deserialize)]
struct RawCamera {
    width: Option<Spanned<Number>>,
    height: Option<Spanned<Number>>,
    f_px: Option<Spanned<Number>>,
    focal_mm: Option<Spanned<Number>>,
    pixel_pitch_um: Option<Spanned<Number>>,
    x0_px: Option<Spanned<Number>>,
    y0_px: Option<Spanned<Number>>,
    fy_px: Option<Spanned<Number>>,
    model: Option<Spanned<String>>,
    noise_px: Option<Spanned<Number>>,
    t_ref_c: Option<Spanned<Number>>,
    k1: Option<Spanned<Number>>,
    k2: Option<Spanned<Number>>,
    k3: Option<Spanned<Number>>,
    p1: Option<Spanned<Number>>,
    p2: Option<Spanned<Number>>,
    s1: Option<Spanned<Number>>,
    s2: Option<Spanned<Number>>,
    a1: Option<Spanned<Number>>,
    a2: Option<Spanned<Number>>,
    a3: Option<Spanned<Number>>,
    a4: Option<Spanned<Number>>,
    a5: Option<Spanned<Number>>,
    a6: Option<Spanned<Number>>,
    a7: Option<Spanned<Number>>,
    free: Option<Spanned<Vec<Spanned<String>>>>,
    site_lat_deg: Option<Spanned<Number>>,
    site_lon_deg: Option<Spanned<Number>>,
    effects: Option<Spanned<RawEffects>>,
}

impl RawCamera {
    /// The value of distortion coefficient `p` (`k1` .. `a7`), if written.
    fn coefficient(&self, p: Param) -> Option<&Spanned<Number>> {
        match p {
            Param::K1 => self.k1.as_ref(),
            Param::K2 => self.k2.as_ref(),
            Param::K3 => self.k3.as_ref(),
            Param::P1 => self.p1.as_ref(),
            Param::P2 => self.p2.as_ref(),
            Param::S1 => self.s1.as_ref(),
            Param::S2 => self.s2.as_ref(),
            Param::A1 => self.a1.as_ref(),
            Param::A2 => self.a2.as_ref(),
            Param::A3 => self.a3.as_ref(),
            Param::A4 => self.a4.as_ref(),
            Param::A5 => self.a5.as_ref(),
            Param::A6 => self.a6.as_ref(),
            Param::A7 => self.a7.as_ref(),
            _ => None,
        }
    }
}

/// The keys of a camera file starcal reads ([`RawCamera`], `[effects]`, and the descriptive
/// `name` and `description`).
const KNOWN_KEYS: [&str; 31] = [
    "effects",
    "free",
    "site_lat_deg",
    "site_lon_deg",
    "a1",
    "a2",
    "a3",
    "a4",
    "a5",
    "a6",
    "a7",
    "width",
    "height",
    "f_px",
    "x0_px",
    "y0_px",
    "fy_px",
    "model",
    "pixel_pitch_um",
    "noise_px",
    "t_ref_c",
    "k1",
    "k2",
    "k3",
    "p1",
    "p2",
    "s1",
    "s2",
    "name",
    "description",
    "focal_mm",
];

/// Parses CAMERA.toml content; `name` is used in error messages (each on the line of the value
/// it is about).
pub fn parse_camera(text: &str, name: &str) -> Result<CameraFile, Error> {
    let table: toml::Table = parse(text, name)?;
    let raw: RawCamera = parse(text, name)?;
    let get =
        |v: Option<&Spanned<Number>>, key: &str, required: bool| -> Result<Option<f64>, Error> {
            if required && v.is_none() {
                return Err(input_err(name, 0, key, "required key is missing"));
            }
            finite(text, name, key, v)
        };
    let line = |v: Option<&Spanned<Number>>| v.map_or(0, |x| line_of(text, x));
    let positive = |v: Option<&Spanned<Number>>, key: &str| -> Result<Option<f64>, Error> {
        match get(v, key, false)? {
            Some(x) if !(x > 0.0) => Err(input_err(
                name,
                line(v),
                key,
                format!("must be positive, found {x}"),
            )),
            x => Ok(x),
        }
    };
    let required = |v: Option<&Spanned<Number>>, key: &str| -> Result<f64, Error> {
        get(v, key, true)?;
        Ok(positive(v, key)?.unwrap_or(1.0))
    };
    let width = required(raw.width.as_ref(), "width")?;
    let height = required(raw.height.as_ref(), "height")?;
    // f_px, or focal_mm with pixel_pitch_um (the angle model's camera files give those)
    let (f, f_key) = match (&raw.f_px, &raw.focal_mm, &raw.pixel_pitch_um) {
        (Some(v), _, _) => (required(Some(v), "f_px")?, v),
        (None, Some(fmm), Some(pitch)) => {
            let fmm_v = required(Some(fmm), "focal_mm")?;
            let pitch_v = required(Some(pitch), "pixel_pitch_um")?;
            (fmm_v * 1000.0 / pitch_v, fmm)
        }
        _ => {
            return Err(input_err(
                name,
                0,
                "f_px",
                "required key is missing (or give focal_mm and pixel_pitch_um)",
            ))
        }
    };
    // sizes no detector has (a unit error, a typo) are errors here, not a misleading scale
    // mismatch blamed on the observations
    let plausible =
        |v: Option<&Spanned<Number>>, key: &str, x: f64, lo: f64, hi: f64| -> Result<(), Error> {
            if (lo..=hi).contains(&x) {
                Ok(())
            } else {
                Err(input_err(
                    name,
                    line(v),
                    key,
                    format!(
                        "{} is outside the plausible {lo:e}..{hi:e} px",
                        crate::error::num_text(x)
                    ),
                ))
            }
        };
    plausible(raw.width.as_ref(), "width", width, 1.0, 1e6)?;
    plausible(raw.height.as_ref(), "height", height, 1.0, 1e6)?;
    let f_name = if raw.f_px.is_some() {
        "f_px"
    } else {
        "focal_mm"
    };
    plausible(Some(f_key), f_name, f, 1.0, 1e8)?;
    let x0 = get(raw.x0_px.as_ref(), "x0_px", true)?.unwrap_or(0.0);
    let y0 = get(raw.y0_px.as_ref(), "y0_px", true)?.unwrap_or(0.0);
    plausible(raw.x0_px.as_ref(), "x0_px", x0, -10.0 * width, 11.0 * width)?;
    plausible(
        raw.y0_px.as_ref(),
        "y0_px",
        y0,
        -10.0 * height,
        11.0 * height,
    )?;
    let model = match &raw.model {
        None => Model::Radial3,
        Some(m) => Model::from_name(m.get_ref()).ok_or_else(|| {
            input_err(
                name,
                line_of(text, m),
                "model",
                format!(
                    "unknown model '{}' (known: pinhole, radial3, brown, angle_thermal)",
                    short(m.get_ref())
                ),
            )
        })?,
    };
    let mut camera = Camera::new(width, height, f, x0, y0, model);
    if let Some(fy) = positive(raw.fy_px.as_ref(), "fy_px")? {
        plausible(raw.fy_px.as_ref(), "fy_px", fy, 1.0, 1e8)?;
        camera.square_pixels = false;
        camera.set(Param::Fy, fy);
    }
    for p in Param::ALL
        .into_iter()
        .filter(|p| p.index() >= Param::K1.index())
    {
        if let Some(v) = get(raw.coefficient(p), p.name(), false)? {
            camera.set(p, v);
        }
    }
    let noise_px = positive(raw.noise_px.as_ref(), "noise_px")?;
    let t_ref_c = get(raw.t_ref_c.as_ref(), "t_ref_c", false)?;
    for (key, v, at) in [
        ("noise_px", noise_px, &raw.noise_px),
        ("t_ref_c", t_ref_c, &raw.t_ref_c),
    ] {
        if let Some((x, what)) = v.and_then(|x| crate::ranges::problem(key, x).map(|w| (x, w))) {
            return Err(input_err(
                name,
                line(at.as_ref()),
                key,
                format!("{} is {what}", crate::error::num_text(x)),
            ));
        }
    }
    let pixel_pitch_um = positive(raw.pixel_pitch_um.as_ref(), "pixel_pitch_um")?;
    if let Some(t) = t_ref_c {
        camera.temp_c = t;
    }
    let free = match &raw.free {
        None => None,
        Some(list) => {
            let mut v = Vec::new();
            for x in list.get_ref() {
                let err = |m: String| input_err(name, line_of(text, x), "free", m);
                let p = param_from_name(x.get_ref()).ok_or_else(|| {
                    err(format!(
                        "'{}' is not a camera parameter name (f_px, x0_px, k1, ...)",
                        short(x.get_ref())
                    ))
                })?;
                if !camera.has_param(p) {
                    return Err(err(format!(
                        "the {} model has no parameter {}",
                        model.name(),
                        p.name()
                    )));
                }
                v.push(p);
            }
            Some(v)
        }
    };
    let lat = get(raw.site_lat_deg.as_ref(), "site_lat_deg", false)?;
    let lon = get(raw.site_lon_deg.as_ref(), "site_lon_deg", false)?;
    let site_deg = match (lat, lon) {
        (None, None) => None,
        (Some(lat), Some(lon)) if (-90.0..=90.0).contains(&lat) => Some((lat, lon)),
        (Some(lat), Some(_)) => {
            return Err(input_err(
                name,
                line(raw.site_lat_deg.as_ref()),
                "site_lat_deg",
                format!("{lat} is not a latitude in [-90, 90]"),
            ))
        }
        (Some(_), None) => {
            return Err(input_err(
                name,
                0,
                "site_lon_deg",
                "site_lat_deg needs site_lon_deg",
            ))
        }
        (None, Some(_)) => {
            return Err(input_err(
                name,
                0,
                "site_lat_deg",
                "site_lon_deg needs site_lat_deg",
            ))
        }
    };
    let site = site_deg.map(|(lat, lon)| crate::diagnose::Site {
        lat: crate::math::deg2rad(lat),
        lon: crate::math::deg2rad(lon),
    });
    let effects = raw
        .effects
        .as_ref()
        .map(|e| parse_effects(e, text, name, site))
        .transpose()?;
    let unknown_keys = table
        .keys()
        .filter(|k| !KNOWN_KEYS.contains(&k.as_str()))
        .cloned()
        .collect();
    Ok(CameraFile {
        camera,
        noise_px,
        pixel_pitch_um,
        t_ref_c,
        free,
        site_deg,
        effects,
        unknown_keys,
    })
}

/// Reference keys of the `[effects]` table.
const EFFECT_REFS: [&str; 9] = [
    "x0_px",
    "y0_px",
    "f_px",
    "fx_over_fy",
    "temp_ref_c",
    "mag_ref",
    "time_ref_s",
    "t0_s",
    "radial_power",
];

/// A table of numbers as written (the references of `[effects]`, an `[effects.NAME]`), by key.
type NumberTable = BTreeMap<Spanned<String>, Spanned<Number>>;

/// The `[effects]` table as written: the reference values ([`EFFECT_REFS`]) and, in the order
/// of their names, the entries of the effects (`None`: a name that is no effect of the library).
#[derive(Default)]
struct RawEffects {
    refs: NumberTable,
    entries: Vec<(Spanned<String>, Option<Spanned<NumberTable>>)>,
}

impl<'de> Deserialize<'de> for RawEffects {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = RawEffects;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("a table [effects]")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut m: A,
            ) -> Result<RawEffects, A::Error> {
                let mut out = RawEffects::default();
                while let Some(k) = m.next_key::<Spanned<String>>()? {
                    if EFFECT_REFS.contains(&k.get_ref().as_str()) {
                        let v = m.next_value()?;
                        out.refs.insert(k, v);
                    } else if crate::diagnose::Effect::from_name(k.get_ref()).is_some() {
                        let v = m.next_value()?;
                        out.entries.push((k, Some(v)));
                    } else {
                        let _: toml::Value = m.next_value()?;
                        out.entries.push((k, None));
                    }
                }
                out.entries.sort_by(|a, b| a.0.get_ref().cmp(b.0.get_ref()));
                Ok(out)
            }
        }
        d.deserialize_map(V)
    }
}

/// The value of `key` in table `t`, if written.
fn entry<'a>(t: &'a NumberTable, key: &str) -> Option<&'a Spanned<Number>> {
    t.iter().find(|(k, _)| k.get_ref() == key).map(|(_, v)| v)
}

/// Parses the `[effects]` table of a camera file: the reference values ([`EFFECT_REFS`]) and a
/// sub-table per carried effect, e.g.
///
/// ```toml
/// [effects]
/// x0_px = 512.0        # the bases' principal point and focal length (the diagnosis's)
/// y0_px = 512.0
/// f_px = 2886.5
/// fx_over_fy = 1.0
/// temp_ref_c = 20.0    # needed by the thermal effects
///
/// [effects.pixel_phase_bias]
/// ax = 0.012
/// ay = -0.008
/// bx = 0.0
/// by = 0.0
/// ```
///
/// Parameters are named as the diagnosis reports them ([`crate::diagnose::carried::Carried::param_names`]);
/// the optional static terms (`s0`, `dx0`, `dy0`, `dk1`) default to 0. Refraction takes `A`
/// (radians) and, without a site in the file, the fitted zenith `lat`, `lst0` (radians).
fn parse_effects(
    raw: &Spanned<RawEffects>,
    text: &str,
    name: &str,
    site: Option<crate::diagnose::Site>,
) -> Result<crate::diagnose::carried::Carried, Error> {
    use crate::diagnose::carried::{Carried, Refraction, Refs, Term, Zenith};
    use crate::diagnose::effects::Kind;
    use crate::diagnose::Effect;
    // the line of [effects], and a finite number of it or of an effect's table
    let effects_line = line_of(text, raw);
    let t = raw.get_ref();
    let finite = |v: Option<&Spanned<Number>>, key: &str| finite(text, name, key, v);
    let reference = |key: &str| finite(entry(&t.refs, key), key);
    let ref_line = |key: &str| entry(&t.refs, key).map_or(effects_line, |v| line_of(text, v));
    let need = |key: &str, why: &str| -> Result<f64, Error> {
        reference(key)?.ok_or_else(|| {
            input_err(
                name,
                effects_line,
                key,
                format!("[effects] needs {key} ({why})"),
            )
        })
    };
    let x0 = need("x0_px", "the principal point the effects were fitted about")?;
    let y0 = need("y0_px", "the principal point the effects were fitted about")?;
    let f = need("f_px", "the focal length the effects were fitted with")?;
    let aspect = reference("fx_over_fy")?.unwrap_or(1.0);
    if !(aspect > 0.0) || !(f > 0.0) {
        let key = if f > 0.0 { "fx_over_fy" } else { "f_px" };
        return Err(input_err(name, ref_line(key), key, "must be positive"));
    }
    let mut refs = Refs {
        x0,
        y0,
        f,
        aspect,
        temp_c: reference("temp_ref_c")?.unwrap_or(0.0),
        mag: reference("mag_ref")?.unwrap_or(0.0),
        time_s: reference("time_ref_s")?.unwrap_or(0.0),
        t0_s: reference("t0_s")?,
        radial_power: 2,
    };
    let mut out = Carried {
        refs,
        terms: Vec::new(),
        refraction: None,
    };
    for (k, v) in &t.entries {
        let key = k.get_ref().as_str();
        let header = format!("effects.{key}");
        let (Some(effect), Some(v)) = (Effect::from_name(key), v) else {
            return Err(input_err(
                name,
                line_of(text, k),
                key,
                format!(
                    "'{key}' is neither a reference value ({}) nor an effect of the library",
                    EFFECT_REFS.join(", ")
                ),
            ));
        };
        let line = line_of(text, v);
        let et = v.get_ref();
        let num = |key: &str| finite(entry(et, key), key);
        if !Carried::carries(effect) {
            return Err(input_err(
                name,
                line,
                key,
                format!(
                    "{key} cannot be carried to new frames (the noise goes in noise_px; wrong identifications are rejected by the robust screen; frame scales belong to the diagnosed frames)"
                ),
            ));
        }
        let names: &[&str] = if effect.kind() == Kind::Refraction {
            &["A", "lat", "lst0"]
        } else {
            Carried::param_names(effect)
        };
        for k in et.keys() {
            let (k_line, k) = (line_of(text, k), k.get_ref().as_str());
            let known = names.contains(&k)
                || (effect == Effect::RadialHighOrder && k == "power")
                || (effect == Effect::AtmosphericRefraction
                    && (k == "site_lat_deg" || k == "site_lon_deg"));
            if !known {
                return Err(input_err(
                    name,
                    k_line,
                    k,
                    format!(
                        "[{header}] has no parameter '{k}' (its parameters: {})",
                        names.join(", ")
                    ),
                ));
            }
        }
        let optional = ["s0", "dk1", "dx0", "dy0", "lat", "lst0"];
        let mut values = [0.0; 4];
        for (c, p) in names.iter().enumerate() {
            match num(p)? {
                Some(x) => values[c] = x,
                None if optional.contains(p) => {}
                None => return Err(input_err(name, line, p, format!("[{header}] needs {p}"))),
            }
        }
        if effect == Effect::RadialHighOrder {
            let m = num("power")?.ok_or_else(|| {
                input_err(
                    name,
                    line,
                    "power",
                    format!("[{header}] needs power (the m of k r^(2m))"),
                )
            })?;
            if !(1.0..=8.0).contains(&m) || m.fract() != 0.0 {
                return Err(input_err(
                    name,
                    entry(et, "power").map_or(line, |v| line_of(text, v)),
                    "power",
                    format!("must be an integer from 1 to 8, found {m}"),
                ));
            }
            refs.radial_power = m as u32;
        }
        if effect.kind() == Kind::Refraction {
            // the table's own site (written with the effects), else the camera file's
            let own = match (num("site_lat_deg")?, num("site_lon_deg")?) {
                (Some(lat), Some(lon)) if (-90.0..=90.0).contains(&lat) => {
                    Some(crate::diagnose::Site {
                        lat: crate::math::deg2rad(lat),
                        lon: crate::math::deg2rad(lon),
                    })
                }
                (None, None) => None,
                _ => {
                    return Err(input_err(
                        name,
                        entry(et, "site_lat_deg").map_or(line, |v| line_of(text, v)),
                        "site_lat_deg",
                        format!(
                            "[{header}] needs both site_lat_deg (in [-90, 90]) and site_lon_deg"
                        ),
                    ))
                }
            };
            let zenith = match (entry(et, "lat"), entry(et, "lst0"), own.or(site)) {
                (Some(_), Some(_), _) => Zenith::Fitted {
                    lat: values[1],
                    lst0: values[2],
                },
                (None, None, Some(s)) => Zenith::Site(s),
                _ => {
                    return Err(input_err(
                        name,
                        line,
                        "lat",
                        format!("[{header}] needs the fitted zenith (lat and lst0) or a site (site_lat_deg, site_lon_deg)"),
                    ))
                }
            };
            out.refraction = Some(Refraction {
                a: values[0],
                zenith,
            });
        } else {
            out.terms.push(Term { effect, values });
        }
    }
    // the library's order, so a file's order does not change the (commuting) sum's rounding
    out.terms.sort_by_key(|t| t.effect);
    out.refs = refs;
    let needs = out.needs();
    for (need, key, what) in [
        (needs.temp_c, "temp_ref_c", "temperature"),
        (needs.mag, "mag_ref", "magnitude"),
        (needs.time_s, "time_ref_s", "time"),
    ] {
        if let Some(e) = need {
            if reference(key)?.is_none()
                && !(key == "time_ref_s" && e == Effect::AtmosphericRefraction.name())
            {
                return Err(input_err(
                    name,
                    effects_line,
                    key,
                    format!("{e} needs the reference {what} {key} in [effects]"),
                ));
            }
        }
    }
    out.validate()
        .map_err(|e| input_err(name, effects_line, "effects", e.to_string()))?;
    Ok(out)
}

/// Parses a TOML text holding an `[effects]` table (as [`effects_to_toml`] writes it); `name`
/// is used in error messages. Refraction with a site's zenith cannot be read this way (the site
/// is a top-level key of a camera file).
pub fn parse_effects_toml(
    text: &str,
    name: &str,
) -> Result<crate::diagnose::carried::Carried, Error> {
    /// A file of effects as written (other keys are ignored).
    #[derive(Deserialize)]
    struct EffectsFile {
        effects: Option<Spanned<RawEffects>>,
    }
    match parse::<EffectsFile>(text, name)?.effects {
        Some(e) => parse_effects(&e, text, name, None),
        None => Err(input_err(name, 0, "effects", "no [effects] table")),
    }
}

/// The `[effects]` tables of carried effects (the reference values, then a table per effect;
/// `sigmas`: a 1-sigma per parameter of each effect, written as comments).
pub fn effects_to_toml(
    c: &crate::diagnose::carried::Carried,
    sigmas: &[(crate::diagnose::Effect, Vec<(String, f64)>)],
) -> String {
    use crate::diagnose::carried::{Carried, Zenith};
    use crate::diagnose::Effect;
    use std::fmt::Write as _;
    let r = &c.refs;
    let mut s = String::from(
        "\n[effects]\n# the values the effects' bases are taken about (those of the diagnosis)\n",
    );
    let _ = writeln!(
        s,
        "x0_px = {:?}\ny0_px = {:?}\nf_px = {:?}\nfx_over_fy = {:?}",
        r.x0, r.y0, r.f, r.aspect
    );
    let needs = c.needs();
    if needs.temp_c.is_some() {
        let _ = writeln!(s, "temp_ref_c = {:?}", r.temp_c);
    }
    if needs.mag.is_some() {
        let _ = writeln!(s, "mag_ref = {:?}", r.mag);
    }
    if c.terms.iter().any(|t| t.effect == Effect::FocalDriftTime) {
        let _ = writeln!(s, "time_ref_s = {:?}", r.time_s);
    }
    if let (Some(t0), Some(rf)) = (r.t0_s, &c.refraction) {
        if matches!(rf.zenith, Zenith::Fitted { .. }) {
            let _ = writeln!(s, "t0_s = {t0:?}");
        }
    }
    let sigma = |e: Effect, p: &str| {
        sigmas
            .iter()
            .find(|(x, _)| *x == e)
            .and_then(|(_, v)| v.iter().find(|(n, _)| n == p))
            .map(|(_, v)| *v)
    };
    let line = |s: &mut String, e: Effect, p: &str, v: f64| {
        let _ = match sigma(e, p) {
            Some(sg) => writeln!(s, "{p} = {v:?}  # +- {sg:.3e}"),
            None => writeln!(s, "{p} = {v:?}"),
        };
    };
    for t in &c.terms {
        let _ = writeln!(
            s,
            "\n[effects.{}]\n# {}",
            t.effect.name(),
            t.effect.description()
        );
        if t.effect == Effect::RadialHighOrder {
            let _ = writeln!(s, "power = {}", r.radial_power);
        }
        for (k, p) in Carried::param_names(t.effect).iter().enumerate() {
            line(&mut s, t.effect, p, t.values[k]);
        }
    }
    if let Some(rf) = &c.refraction {
        let e = Effect::AtmosphericRefraction;
        let _ = writeln!(
            s,
            "\n[effects.{}]\n# {}; A in radians ({:.2} arcsec)",
            e.name(),
            e.description(),
            rf.a * crate::ARCSEC_PER_RAD
        );
        line(&mut s, e, "A", rf.a);
        if let Zenith::Site(site) = rf.zenith {
            let _ = writeln!(
                s,
                "# the zenith of the site at each frame's time_s (seconds since J2000.0 UT1)\nsite_lat_deg = {:?}\nsite_lon_deg = {:?}",
                crate::math::rad2deg(site.lat),
                crate::math::rad2deg(site.lon)
            );
        }
        if let Zenith::Fitted { lat, lst0 } = rf.zenith {
            let _ = writeln!(
                s,
                "# the fitted zenith: latitude {:.4} deg, sidereal time {:.4} deg at t0_s",
                crate::math::rad2deg(lat),
                crate::math::rad2deg(lst0)
            );
            line(&mut s, e, "lat", lat);
            line(&mut s, e, "lst0", lst0);
        }
    }
    s
}

/// Writes a camera as CAMERA.toml text.
pub fn camera_to_toml(camera: &Camera, noise_px: Option<f64>) -> String {
    let mut s = String::new();
    s.push_str(&format!("model = \"{}\"\n", camera.model.name()));
    s.push_str(&format!(
        "width = {}\nheight = {}\n",
        camera.width, camera.height
    ));
    for p in Param::ALL {
        if camera.has_param(p) {
            s.push_str(&format!("{} = {:e}\n", p.name(), camera.get(p)));
        }
    }
    if let Some(n) = noise_px {
        s.push_str(&format!("noise_px = {n}\n"));
    }
    if camera.temp_c != 0.0 {
        s.push_str(&format!("t_ref_c = {:?}\n", camera.temp_c));
    }
    s
}

/// The camera file text `original` with the values of `camera` (every parameter its model
/// has, `fy_px` for non-square pixels) and the top-level keys of `set` (`(key, TOML value)`,
/// such as `noise_px`) written in: a key the file has keeps its place, its spelling (quoted or
/// bare) and its comment, with the new value; a key it lacks is added after the last top-level
/// key. Everything else (comments, `name`, `focal_mm`, `pixel_pitch_um`, `t_ref_c`, `free`, the
/// site, the `[effects]` tables) stays as it was, so reading the result gives the file's camera
/// with the new values, and read -> write -> read gives the same camera.
///
/// The edit is made on the TOML document itself (`toml_edit`), so any spelling TOML allows is
/// kept. The result is read back and compared with `camera`; should that ever fail (a file
/// that does not parse as TOML, a key that is not a plain value), the camera is written afresh
/// rather than left unreadable or wrong, with a comment that says so.
pub fn update_camera_text(original: &str, camera: &Camera, set: &[(&str, String)]) -> String {
    let mut values: Vec<(String, String)> = Vec::new();
    let table = original.parse::<toml::Table>().ok();
    let has = |key: &str| table.as_ref().is_some_and(|t| t.contains_key(key));
    if camera.model.name() != "radial3" || has("model") {
        values.push(("model".into(), format!("\"{}\"", camera.model.name())));
    }
    for p in Param::ALL {
        if camera.has_param(p) && (p != Param::Fy || !camera.square_pixels) {
            values.push((p.name().into(), format!("{:e}", camera.get(p))));
        }
    }
    if camera.temp_c != 0.0 || has("t_ref_c") {
        values.push(("t_ref_c".into(), format!("{:?}", camera.temp_c)));
    }
    for (k, v) in set {
        values.push(((*k).into(), v.clone()));
    }
    let edited = edit_top_level(original, &values);
    match edited {
        Some(out) if parse_camera(&out, "").is_ok_and(|f| same_camera(&f.camera, camera)) => out,
        _ => {
            let noise = set
                .iter()
                .find(|(k, _)| *k == "noise_px")
                .and_then(|(_, v)| v.parse::<f64>().ok())
                .or_else(|| parse_camera(original, "").ok().and_then(|f| f.noise_px));
            let mut fresh = String::from(
                "# written afresh: the camera file's keys could not be edited in place\n",
            );
            fresh.push_str(&camera_to_toml(camera, noise));
            for (k, v) in set.iter().filter(|(k, _)| *k != "noise_px") {
                fresh.push_str(&format!("{k} = {v}\n"));
            }
            fresh
        }
    }
}

/// `text` with the top-level keys `values` (`(key, TOML value text)`) set: an existing plain
/// value is replaced in place with its decor (the spaces and the comment around it) kept; a
/// missing key is appended to the top-level table. `None` when `text` is not TOML, a value is
/// not a TOML value, or a key names something other than a plain value (a table).
fn edit_top_level(text: &str, values: &[(String, String)]) -> Option<String> {
    let mut doc = text.parse::<toml_edit::DocumentMut>().ok()?;
    let root = doc.as_table_mut();
    for (k, v) in values {
        let mut value = v.parse::<toml_edit::Value>().ok()?;
        match root.get_mut(k) {
            Some(item) => {
                let old = item.as_value()?;
                *value.decor_mut() = old.decor().clone();
                *item = toml_edit::Item::Value(value);
            }
            None => {
                root.insert(k, toml_edit::Item::Value(value));
            }
        }
    }
    let mut out = doc.to_string();
    if !out.ends_with('\n') {
        out.push('\n');
    }
    Some(out)
}

/// Whether two cameras are the same camera: the model, detector, reference temperature and
/// every parameter the model has (`fy_px` only for non-square pixels; a square-pixel camera's
/// unused `fy` slot does not count).
pub fn same_camera(a: &Camera, b: &Camera) -> bool {
    a.model == b.model
        && a.width == b.width
        && a.height == b.height
        && a.square_pixels == b.square_pixels
        && a.temp_c == b.temp_c
        && Param::ALL
            .into_iter()
            .filter(|p| a.has_param(*p) && (*p != Param::Fy || !a.square_pixels))
            .all(|p| a.get(p) == b.get(p))
}
