//! The one CSV reader of starcal's input tables: OBS.csv ([`super::obs`]), the truth files of
//! `starcal ekf --truth` and the angle-model samples of `starcal fit-angle-model`.
//!
//! Comma-separated, no quoting; a header row naming the columns (matched without regard to
//! case) at the first line that is neither blank nor a `#` comment; blank and comment lines
//! skipped everywhere; a UTF-8 byte-order mark and CRLF line ends accepted; fields trimmed.
//! Every error names the file, the 1-based line and the field ([`Error::Input`]), and rows are
//! read one at a time, so the first problem of a file is the one reported.

use super::input_err;
use crate::error::short;
use crate::Error;
use std::string::String;
use std::vec::Vec;

/// A CSV table: its header, and its rows read one at a time by [`Table::records`].
#[derive(Debug, Clone)]
pub struct Table<'a> {
    name: &'a str,
    header: Vec<String>,
    header_line: usize,
    body: &'a [u8],
}

/// One data row of a [`Table`].
#[derive(Debug, Clone)]
pub struct Record<'a> {
    /// Its 1-based line in the file.
    pub line: usize,
    name: &'a str,
    fields: Vec<&'a str>,
}

/// The text of line `lineno` of `raw` bytes: `None` for a blank or comment line.
fn content<'a>(name: &str, lineno: usize, raw: &'a [u8]) -> Result<Option<&'a str>, Error> {
    let text =
        core::str::from_utf8(raw).map_err(|_| input_err(name, lineno, "", "not valid UTF-8"))?;
    let text = text.strip_suffix('\r').unwrap_or(text);
    let text = if lineno == 1 {
        text.trim_start_matches('\u{feff}')
    } else {
        text
    };
    let t = text.trim();
    Ok((!t.is_empty() && !t.starts_with('#')).then_some(t))
}

/// The first line of `bytes` and the rest after its newline (none at the end).
fn split_line(bytes: &[u8]) -> (&[u8], Option<&[u8]>) {
    match bytes.iter().position(|&b| b == b'\n') {
        Some(p) => (&bytes[..p], Some(&bytes[p + 1..])),
        None => (bytes, None),
    }
}

impl<'a> Table<'a> {
    /// The table of `bytes` (file `name`, for the errors): its header read, its rows not yet.
    pub fn parse(bytes: &'a [u8], name: &'a str) -> Result<Self, Error> {
        let mut rest = Some(bytes);
        let mut lineno = 0;
        while let Some(r) = rest {
            let (raw, tail) = split_line(r);
            lineno += 1;
            rest = tail;
            if let Some(t) = content(name, lineno, raw)? {
                return Ok(Table {
                    name,
                    header: t
                        .split(',')
                        .map(|s| s.trim().to_ascii_lowercase())
                        .collect(),
                    header_line: lineno,
                    body: tail.unwrap_or(&[]),
                });
            }
        }
        Err(input_err(name, 0, "", "empty file: no header row"))
    }

    /// The header's column names, lower case.
    pub fn header(&self) -> &[String] {
        &self.header
    }

    /// The column named `c` (lower case), if the header has it; a column named twice is an
    /// error.
    pub fn column(&self, c: &str) -> Result<Option<usize>, Error> {
        let mut found = self.header.iter().enumerate().filter(|(_, h)| *h == c);
        let first = found.next().map(|(j, _)| j);
        if found.next().is_some() {
            return Err(input_err(
                self.name,
                self.header_line,
                c,
                "column appears more than once in the header",
            ));
        }
        Ok(first)
    }

    /// The column named `c`, which the file must have.
    pub fn required_column(&self, c: &str) -> Result<usize, Error> {
        self.column(c)?.ok_or_else(|| self.missing(c))
    }

    /// The error of a required column `c` the header lacks.
    pub fn missing(&self, c: &str) -> Error {
        input_err(
            self.name,
            self.header_line,
            c,
            format!(
                "missing required column '{c}' in the header (found: {})",
                short(&self.header.join(","))
            ),
        )
    }

    /// The data rows in file order, each with as many fields as the header.
    pub fn records(&self) -> Records<'a> {
        Records {
            name: self.name,
            width: self.header.len(),
            rest: Some(self.body),
            line: self.header_line,
        }
    }
}

/// The rows of a [`Table`], one at a time.
#[derive(Debug, Clone)]
pub struct Records<'a> {
    name: &'a str,
    width: usize,
    rest: Option<&'a [u8]>,
    line: usize,
}

impl<'a> Iterator for Records<'a> {
    type Item = Result<Record<'a>, Error>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(r) = self.rest {
            let (raw, tail) = split_line(r);
            self.line += 1;
            self.rest = tail;
            let text = match content(self.name, self.line, raw) {
                Ok(Some(t)) => t,
                Ok(None) => continue,
                Err(e) => {
                    self.rest = None;
                    return Some(Err(e));
                }
            };
            let fields: Vec<&str> = text.split(',').map(str::trim).collect();
            if fields.len() != self.width {
                self.rest = None;
                return Some(Err(input_err(
                    self.name,
                    self.line,
                    "",
                    format!(
                        "expected {} fields as in the header, found {}",
                        self.width,
                        fields.len()
                    ),
                )));
            }
            return Some(Ok(Record {
                line: self.line,
                name: self.name,
                fields,
            }));
        }
        None
    }
}

impl<'a> Record<'a> {
    /// The text of column `col`, if the table has it and the field is not empty.
    pub fn text(&self, col: Option<usize>) -> Option<&'a str> {
        col.and_then(|c| self.fields.get(c).copied())
            .filter(|s| !s.is_empty())
    }

    /// The finite number of column `col` (`label` names it in errors), if the table has it and
    /// the field is not empty.
    pub fn number(&self, col: Option<usize>, label: &str) -> Result<Option<f64>, Error> {
        let Some(s) = self.text(col) else {
            return Ok(None);
        };
        let v: f64 = s.parse().map_err(|_| {
            input_err(
                self.name,
                self.line,
                label,
                format!("'{}' is not a number", short(s)),
            )
        })?;
        if !v.is_finite() {
            return Err(input_err(
                self.name,
                self.line,
                label,
                format!("'{s}' is not a finite number"),
            ));
        }
        Ok(Some(v))
    }

    /// The finite number of the required column `col` (`label` names it in errors).
    pub fn required(&self, col: usize, label: &str) -> Result<f64, Error> {
        self.number(Some(col), label)?
            .ok_or_else(|| input_err(self.name, self.line, label, "required value is empty"))
    }

    /// An error of this row's field `label`.
    pub fn error(&self, label: &str, message: impl Into<String>) -> Error {
        input_err(self.name, self.line, label, message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> Table<'_> {
        Table::parse(text.as_bytes(), "t.csv").unwrap()
    }

    #[test]
    fn header_rows_comments_and_line_numbers() {
        let t = table("\u{feff}# a comment\n\nA, b ,c\r\n1,2,3\n# skip\n\n4, ,6\n");
        assert_eq!(t.header(), ["a", "b", "c"]);
        assert_eq!(t.required_column("c").unwrap(), 2);
        assert_eq!(t.column("d").unwrap(), None);
        let rows: Vec<Record<'_>> = t.records().collect::<Result<_, _>>().unwrap();
        assert_eq!(rows.iter().map(|r| r.line).collect::<Vec<_>>(), [4, 7]);
        assert_eq!(rows[0].required(0, "a").unwrap(), 1.0);
        assert_eq!(rows[1].number(Some(1), "b").unwrap(), None);
        assert_eq!(rows[1].text(Some(2)), Some("6"));
        assert_eq!(rows[1].text(None), None);
    }

    #[test]
    fn every_error_names_the_file_line_and_field() {
        let msg = |e: Error| e.to_string();
        assert!(msg(Table::parse(b"# only\n", "t.csv").unwrap_err()).contains("no header row"));
        let t = table("a,b,a\n1,2,3\n");
        assert!(msg(t.column("a").unwrap_err()).contains("t.csv:1"));
        let t = table("x,y\n1,2\n1,2,3\n");
        let e = t.records().nth(1).unwrap().unwrap_err();
        assert!(msg(e).contains("expected 2 fields"));
        let t = table("x,y\n1,zz\n3,inf\n,\n");
        let r: Vec<_> = t.records().map(Result::unwrap).collect();
        let e = msg(r[0].required(1, "y").unwrap_err());
        assert!(
            e.contains("t.csv:2") && e.contains("'y'") && e.contains("not a number"),
            "{e}"
        );
        assert!(msg(r[1].required(1, "y").unwrap_err()).contains("not a finite number"));
        assert!(msg(r[2].required(0, "x").unwrap_err()).contains("required value is empty"));
        assert!(msg(t.missing("z")).contains("missing required column 'z'"));
        let e = Table::parse(b"x\n1\n\xff\n", "t.csv").unwrap();
        let e = e.records().nth(1).unwrap().unwrap_err();
        assert!(msg(e).contains("t.csv:3"));
    }
}
