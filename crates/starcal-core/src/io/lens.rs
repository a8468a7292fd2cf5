//! Lens prescriptions (TOML): the surfaces, glasses and reference temperature of a lens, and
//! the lens built from them with the bundled glass catalog.

use super::spanned::{line_of, parse, Number};
use super::{input_err, read_text_file};
use crate::error::short;
use crate::Error;
use serde::Deserialize;
use std::string::String;
use std::vec::Vec;
use toml::Spanned;

/// Reads a lens prescription (TOML, see [`parse_prescription`]).
pub fn read_prescription(path: &std::path::Path) -> Result<crate::optics::Prescription, Error> {
    parse_prescription(&read_text_file(path)?, &path.display().to_string())
}

/// Parses a lens prescription:
///
/// ```toml
/// name = "..."; source = "..."
/// wavelength_um = 0.54          # design wavelength
/// t_ref_c = 0.0                 # temperature of the geometry below
/// medium = "vacuum"             # or "air" (with pressure_atm, default 1)
/// housing = "aluminium"         # or housing_cte_per_k = 23.6e-6
/// scale_to_efl_mm = 45.0        # optional: scale the prescription to this focal length
/// refocus = true                # optional: detector at the paraxial focus at t_ref_c
/// focal_mm = 45.0               # optional: f of eq. 12 (default: paraxial EFL)
/// f_number = 1.2                # optional, informational
/// [[surface]]                   # in order; radius_mm = inf (or 0) for a plane
/// radius_mm = 56.2
/// thickness_mm = 8.75           # to the next surface; the last one: to the detector
/// glass = "SF1"                 # glass after the surface; omit for a gap
/// stop = true                   # exactly one surface
/// ```
pub fn parse_prescription(text: &str, name: &str) -> Result<crate::optics::Prescription, Error> {
    use crate::optics::{lens::ALUMINIUM_CTE, Medium, Prescription, SurfaceSpec};
    let raw: RawPrescription = parse(text, name)?;
    let at = |v: &Spanned<Number>| line_of(text, v);
    // a number that must not be NaN (inf is a plane's radius)
    let num = |v: &Option<Spanned<Number>>, key: &str| -> Result<Option<f64>, Error> {
        match v {
            Some(x) if x.get_ref().0.is_nan() => {
                Err(input_err(name, at(x), key, "must be a number, not nan"))
            }
            Some(x) => Ok(Some(x.get_ref().0)),
            None => Ok(None),
        }
    };
    let wavelength_um = num(&raw.wavelength_um, "wavelength_um")?
        .ok_or_else(|| input_err(name, 0, "wavelength_um", "required key is missing"))?;
    let t_ref_c = num(&raw.t_ref_c, "t_ref_c")?.unwrap_or(20.0);
    let medium = match raw
        .medium
        .as_ref()
        .map(|m| (m.get_ref().as_str(), line_of(text, m)))
    {
        None | Some(("vacuum", _)) => Medium::Vacuum,
        Some(("air", _)) => Medium::Air {
            p_rel: num(&raw.pressure_atm, "pressure_atm")?.unwrap_or(1.0),
        },
        Some((other, line)) => {
            return Err(input_err(
                name,
                line,
                "medium",
                format!("unknown medium '{}' (vacuum or air)", short(other)),
            ))
        }
    };
    let housing = raw
        .housing
        .as_ref()
        .map(|h| (h.get_ref().as_str(), line_of(text, h)));
    let housing_cte_per_k = match (num(&raw.housing_cte_per_k, "housing_cte_per_k")?, housing) {
        (Some(c), _) => c,
        (None, None | Some(("aluminium" | "aluminum", _))) => ALUMINIUM_CTE,
        (None, Some(("titanium", _))) => 8.6e-6,
        (None, Some(("invar", _))) => 1.2e-6,
        (None, Some((other, line))) => {
            return Err(input_err(
                name,
                line,
                "housing",
                format!(
                    "unknown housing material '{}' (aluminium, titanium, invar, or give housing_cte_per_k)",
                    short(other)
                ),
            ))
        }
    };
    let Some(surfs) = raw.surface.filter(|s| !s.is_empty()) else {
        return Err(input_err(name, 0, "surface", "no [[surface]] tables"));
    };
    let mut surfaces = Vec::with_capacity(surfs.len());
    for sp in &surfs {
        let line = line_of(text, sp);
        let t = sp.get_ref();
        let required = |v: &Option<Spanned<Number>>, key: &str| -> Result<f64, Error> {
            num(v, key)?.ok_or_else(|| input_err(name, line, key, "required key is missing"))
        };
        let radius_mm = required(&t.radius_mm, "radius_mm")?;
        let thickness_mm = required(&t.thickness_mm, "thickness_mm")?;
        if !thickness_mm.is_finite() || thickness_mm < 0.0 {
            return Err(input_err(
                name,
                t.thickness_mm.as_ref().map_or(line, at),
                "thickness_mm",
                "must be finite and non-negative",
            ));
        }
        let glass = t
            .glass
            .clone()
            .filter(|g| !(g.eq_ignore_ascii_case("air") || g.is_empty()));
        surfaces.push(SurfaceSpec {
            radius_mm,
            thickness_mm,
            glass,
            stop: t.stop.unwrap_or(false),
        });
    }
    Ok(Prescription {
        name: raw.name.unwrap_or_default(),
        source: raw.source.unwrap_or_default(),
        wavelength_um,
        t_ref_c,
        medium,
        housing_cte_per_k,
        scale_to_efl_mm: num(&raw.scale_to_efl_mm, "scale_to_efl_mm")?,
        refocus: raw.refocus.unwrap_or(false),
        focal_mm: match (num(&raw.focal_mm, "focal_mm")?, &raw.focal_mm) {
            (Some(f), Some(v)) if !(f > 0.0) => {
                return Err(input_err(
                    name,
                    at(v),
                    "focal_mm",
                    format!("must be positive, found {f}"),
                ))
            }
            (f, _) => f,
        },
        f_number: num(&raw.f_number, "f_number")?,
        surfaces,
    })
}

/// A prescription as written (see [`parse_prescription`]); other keys are ignored.
#[derive(Deserialize)]
struct RawPrescription {
    name: Option<String>,
    source: Option<String>,
    wavelength_um: Option<Spanned<Number>>,
    t_ref_c: Option<Spanned<Number>>,
    medium: Option<Spanned<String>>,
    pressure_atm: Option<Spanned<Number>>,
    housing: Option<Spanned<String>>,
    housing_cte_per_k: Option<Spanned<Number>>,
    scale_to_efl_mm: Option<Spanned<Number>>,
    refocus: Option<bool>,
    focal_mm: Option<Spanned<Number>>,
    f_number: Option<Spanned<Number>>,
    surface: Option<Vec<Spanned<RawSurface>>>,
}

/// One `[[surface]]` as written.
#[derive(Deserialize)]
struct RawSurface {
    radius_mm: Option<Spanned<Number>>,
    thickness_mm: Option<Spanned<Number>>,
    glass: Option<String>,
    stop: Option<bool>,
}

/// Reads a prescription and builds the lens with the bundled glass catalog; a glass that is not
/// in the catalog is an error naming the file and the surface.
pub fn load_lens(path: &std::path::Path) -> Result<crate::optics::Lens, Error> {
    parse_lens(&read_text_file(path)?, &path.display().to_string())
}

/// [`load_lens`] from the text of a prescription (`name` is the file named in errors).
pub fn parse_lens(text: &str, name: &str) -> Result<crate::optics::Lens, Error> {
    let p = parse_prescription(text, name)?;
    let cat = crate::optics::GlassCatalog::bundled()?;
    let file = name;
    for (k, s) in p.surfaces.iter().enumerate() {
        if let Some(g) = &s.glass {
            if cat.get(g).is_none() {
                let known: Vec<&str> = cat.glasses.iter().map(|g| g.name.as_str()).collect();
                return Err(input_err(
                    file,
                    0,
                    "glass",
                    format!(
                        "surface {}: glass '{g}' is not in the bundled catalog ({})",
                        k + 1,
                        known.join(", ")
                    ),
                ));
            }
        }
    }
    crate::optics::Lens::new(p, &cat).map_err(|e| input_err(file, 0, "", e.to_string()))
}
