//! Lens prescriptions (TOML): the surfaces, glasses and reference temperature of a lens, and
//! the lens built from them with the bundled glass catalog.

use super::{input_err, key_line, read_text_file};
use crate::Error;
use std::string::{String, ToString};
use std::vec::Vec;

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
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let line = e.span().map_or(0, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        input_err(name, line, "", e.message().to_string())
    })?;
    let num = |t: &toml::Table, key: &str, line: usize| -> Result<Option<f64>, Error> {
        match t.get(key) {
            None => Ok(None),
            Some(toml::Value::Float(f)) if !f.is_nan() => Ok(Some(*f)),
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(other) => Err(input_err(
                name,
                line,
                key,
                format!("expected a number, found {}", other.type_str()),
            )),
        }
    };
    let string = |key: &str| -> Result<Option<String>, Error> {
        match table.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s.clone())),
            Some(other) => Err(input_err(
                name,
                key_line(text, key),
                key,
                format!("expected a string, found {}", other.type_str()),
            )),
        }
    };
    let wavelength_um = num(&table, "wavelength_um", key_line(text, "wavelength_um"))?
        .ok_or_else(|| input_err(name, 0, "wavelength_um", "required key is missing"))?;
    let t_ref_c = num(&table, "t_ref_c", key_line(text, "t_ref_c"))?.unwrap_or(20.0);
    let medium = match string("medium")?.as_deref() {
        None | Some("vacuum") => Medium::Vacuum,
        Some("air") => Medium::Air {
            p_rel: num(&table, "pressure_atm", key_line(text, "pressure_atm"))?.unwrap_or(1.0),
        },
        Some(other) => {
            return Err(input_err(
                name,
                key_line(text, "medium"),
                "medium",
                format!("unknown medium '{other}' (vacuum or air)"),
            ))
        }
    };
    let housing_cte_per_k = match (num(&table, "housing_cte_per_k", key_line(text, "housing_cte_per_k"))?, string("housing")?.as_deref()) {
        (Some(c), _) => c,
        (None, None | Some("aluminium" | "aluminum")) => ALUMINIUM_CTE,
        (None, Some("titanium")) => 8.6e-6,
        (None, Some("invar")) => 1.2e-6,
        (None, Some(other)) => {
            return Err(input_err(
                name,
                key_line(text, "housing"),
                "housing",
                format!("unknown housing material '{other}' (aluminium, titanium, invar, or give housing_cte_per_k)"),
            ))
        }
    };
    let refocus = match table.get("refocus") {
        None => false,
        Some(toml::Value::Boolean(b)) => *b,
        Some(_) => {
            return Err(input_err(
                name,
                key_line(text, "refocus"),
                "refocus",
                "expected true or false",
            ))
        }
    };
    let Some(toml::Value::Array(surfs)) = table.get("surface") else {
        return Err(input_err(name, 0, "surface", "no [[surface]] tables"));
    };
    // line of the k-th [[surface]] header, for messages
    let surface_lines: Vec<usize> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with("[[surface]]"))
        .map(|(i, _)| i + 1)
        .collect();
    let mut surfaces = Vec::with_capacity(surfs.len());
    for (k, v) in surfs.iter().enumerate() {
        let line = surface_lines.get(k).copied().unwrap_or(0);
        let toml::Value::Table(t) = v else {
            return Err(input_err(name, line, "surface", "expected a table"));
        };
        let radius_mm = num(t, "radius_mm", line)?
            .ok_or_else(|| input_err(name, line, "radius_mm", "required key is missing"))?;
        let thickness_mm = num(t, "thickness_mm", line)?
            .ok_or_else(|| input_err(name, line, "thickness_mm", "required key is missing"))?;
        if !thickness_mm.is_finite() || thickness_mm < 0.0 {
            return Err(input_err(
                name,
                line,
                "thickness_mm",
                "must be finite and non-negative",
            ));
        }
        let glass = match t.get("glass") {
            None => None,
            Some(toml::Value::String(g)) if g.eq_ignore_ascii_case("air") || g.is_empty() => None,
            Some(toml::Value::String(g)) => Some(g.clone()),
            Some(_) => return Err(input_err(name, line, "glass", "expected a glass name")),
        };
        let stop = matches!(t.get("stop"), Some(toml::Value::Boolean(true)));
        surfaces.push(SurfaceSpec {
            radius_mm,
            thickness_mm,
            glass,
            stop,
        });
    }
    Ok(Prescription {
        name: string("name")?.unwrap_or_default(),
        source: string("source")?.unwrap_or_default(),
        wavelength_um,
        t_ref_c,
        medium,
        housing_cte_per_k,
        scale_to_efl_mm: num(&table, "scale_to_efl_mm", key_line(text, "scale_to_efl_mm"))?,
        refocus,
        focal_mm: match num(&table, "focal_mm", key_line(text, "focal_mm"))? {
            Some(f) if !(f > 0.0) => {
                return Err(input_err(
                    name,
                    key_line(text, "focal_mm"),
                    "focal_mm",
                    format!("must be positive, found {f}"),
                ))
            }
            f => f,
        },
        f_number: num(&table, "f_number", key_line(text, "f_number"))?,
        surfaces,
    })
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
