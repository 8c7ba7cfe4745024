//! Whitespace-separated tokens of an ASCII file, with the line number kept for errors.
//! Shared by the ASCII PLY body and ASCII STL readers.
pub(crate) struct Tokens<'a> {
    pub bytes: &'a [u8],
    pub pos: usize,
    /// Line of `pos` (counted from whatever the caller started at).
    pub line: usize,
}

impl<'a> Tokens<'a> {
    /// The next token, skipping whitespace (and counting the newlines it skips).
    pub fn next_token(&mut self) -> Option<&'a [u8]> {
        while let Some(&b) = self.bytes.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        while self.bytes.get(self.pos).is_some_and(|b| !b.is_ascii_whitespace()) {
            self.pos += 1;
        }
        (self.pos > start).then(|| &self.bytes[start..self.pos])
    }
}
