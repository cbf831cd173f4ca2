//! The little CSV this project writes: comma-separated, no quoting, one header row.

use std::path::Path;

use super::ReportError;

type Lines<'a> = Box<dyn Iterator<Item = (usize, &'a str)> + 'a>;

/// A CSV text being read: its header, then its data rows one at a time.
pub(crate) struct Reader<'a> {
    path: &'a Path,
    /// Header names, trimmed and unique.
    pub header: Vec<&'a str>,
    lines: Lines<'a>,
}

impl std::fmt::Debug for Reader<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reader")
            .field("path", &self.path)
            .field("header", &self.header)
            .finish_non_exhaustive()
    }
}

impl<'a> Reader<'a> {
    /// Reads the header of `text` (the contents of `path`); names must be unique.
    pub(crate) fn new(path: &'a Path, text: &'a str) -> Result<Self, ReportError> {
        let mut lines: Lines<'a> = Box::new(
            text.lines()
                .enumerate()
                .map(|(k, line)| (k + 1, line.trim()))
                .filter(|(_, line)| !line.is_empty()),
        );
        let Some((_, header_line)) = lines.next() else {
            return Err(bad_header(path, "the file is empty".into()));
        };
        let header: Vec<&str> = header_line.split(',').map(str::trim).collect();
        for (k, name) in header.iter().enumerate() {
            if name.is_empty() {
                return Err(bad_header(path, format!("column {} has no name", k + 1)));
            }
            if header[..k].contains(name) {
                return Err(bad_header(path, format!("column `{name}` appears twice")));
            }
        }
        Ok(Self {
            path,
            header,
            lines,
        })
    }

    /// Puts the next non-blank row's fields into `fields` and returns its
    /// 1-based line number, or `None` at the end. A row whose field count
    /// differs from the header's is an error.
    pub(crate) fn next_row(
        &mut self,
        fields: &mut Vec<&'a str>,
    ) -> Result<Option<usize>, ReportError> {
        let Some((line, text)) = self.lines.next() else {
            return Ok(None);
        };
        fields.clear();
        fields.extend(text.split(',').map(str::trim));
        if fields.len() != self.header.len() {
            return Err(ReportError::RowLength {
                path: self.path.to_path_buf(),
                line,
                expected: self.header.len(),
                found: fields.len(),
            });
        }
        Ok(Some(line))
    }

    /// Parses field `column` of row `line` as a number.
    pub(crate) fn number(
        &self,
        line: usize,
        column: usize,
        value: &str,
    ) -> Result<f64, ReportError> {
        value.parse().map_err(|_| ReportError::NotNumeric {
            path: self.path.to_path_buf(),
            line,
            column: self.header.get(column).copied().unwrap_or("?").to_string(),
            column_index: column + 1,
            value: value.to_string(),
        })
    }

    /// The position of the column called `name`.
    pub(crate) fn column(&self, name: &str) -> Result<usize, ReportError> {
        self.header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| bad_header(self.path, format!("no `{name}` column")))
    }
}

pub(crate) fn bad_header(path: &Path, reason: String) -> ReportError {
    ReportError::BadHeader {
        path: path.to_path_buf(),
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(text: &str) -> Result<Vec<(usize, Vec<String>)>, ReportError> {
        let mut r = Reader::new(Path::new("x.csv"), text)?;
        let mut fields = Vec::new();
        let mut out = Vec::new();
        while let Some(line) = r.next_row(&mut fields)? {
            out.push((line, fields.iter().map(|f| f.to_string()).collect()));
        }
        Ok(out)
    }

    #[test]
    fn blank_lines_are_skipped_and_line_numbers_kept() {
        let r = rows("a,b\n\n1,2\r\n3, 4\n").expect("valid");
        assert_eq!(r.len(), 2);
        assert_eq!(r[1], (4, vec!["3".to_string(), "4".to_string()]));
    }

    #[test]
    fn duplicate_header_names_are_rejected() {
        let e = rows("a,a\n1,2\n").expect_err("duplicate");
        assert!(e.to_string().contains("`a` appears twice"), "{e}");
    }

    #[test]
    fn short_row_names_its_line() {
        let e = rows("a,b\n1,2\n3\n").expect_err("short");
        assert!(
            e.to_string()
                .contains("x.csv:3: expected 2 fields, found 1"),
            "{e}"
        );
    }
}
