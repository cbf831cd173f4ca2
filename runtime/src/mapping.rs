//! A shared read-write mapping of a whole file, unmapped on drop: what the
//! core ledger and the crash journal are made of. Its bytes are in the page
//! cache, shared by every process that maps the file, and outlive the
//! process that wrote them.

use std::fs::{File, OpenOptions};
use std::io;
use std::path::Path;

/// A `MAP_SHARED`, read-write mapping of a file's first `len` bytes.
#[derive(Debug)]
pub(crate) struct SharedMapping {
    base: *mut u8,
    len: usize,
}

// SAFETY: the mapping is plain memory valid until `Drop`; what its owners
// share of it across threads they access atomically (see each owner).
unsafe impl Send for SharedMapping {}
// SAFETY: as above.
unsafe impl Sync for SharedMapping {}

impl SharedMapping {
    /// Creates (or truncates) the file at `path`, `len` zero bytes long,
    /// and maps it.
    pub(crate) fn create(path: &Path, len: usize, populate: bool) -> io::Result<Self> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)?;
        file.set_len(len.max(1) as u64)?;
        Self::new(&file, len, populate)
    }

    /// Maps the first `len` bytes of `file`, which is at least that long
    /// (`populate`: fault every page in now, not at its first use).
    pub(crate) fn new(file: &File, len: usize, populate: bool) -> io::Result<Self> {
        use std::os::fd::AsRawFd;
        let len = len.max(1);
        let flags = libc::MAP_SHARED | if populate { libc::MAP_POPULATE } else { 0 };
        // SAFETY: a fresh shared mapping of `len` bytes of an open file that
        // is at least that long; the result is checked below.
        let base = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                flags,
                file.as_raw_fd(),
                0,
            )
        };
        if base == libc::MAP_FAILED {
            return Err(io::Error::last_os_error());
        }
        Ok(Self {
            base: base.cast(),
            len,
        })
    }

    /// The mapping's first byte (page-aligned).
    pub(crate) fn base(&self) -> *mut u8 {
        self.base
    }

    /// Its length, bytes.
    pub(crate) fn len(&self) -> usize {
        self.len
    }
}

impl Drop for SharedMapping {
    fn drop(&mut self) {
        // SAFETY: `base` and `len` are those of the mapping made in `new`.
        unsafe {
            libc::munmap(self.base.cast(), self.len);
        }
    }
}
