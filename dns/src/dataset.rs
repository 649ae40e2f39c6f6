//! The TURB dataset file: a versioned, self-describing, checksummed record of
//! flow frames, memory-mapped on load.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! [0, 128)            prefix: magic "RLFLOWTB", format version (u32), values per
//!                     point (u32), data offset, data length, header offset,
//!                     header length (u64 each), sha256 of the header, sha256 of
//!                     the data
//! [128, 4096)         zero padding, so that the data is page-aligned for mmap
//! [4096, 4096 + D)    data: frames × grid × grid points × `fields` f32 values,
//!                     frame-major, then z row, then x, fields interleaved per
//!                     point (one field, the stream function ψ, in version 1)
//! [4096 + D, end)     header: JSON ([`Header`]): grid, dt, frames, solver
//!                     parameters, seed, field names, statistics, probes
//! ```
//!
//! The header sits after the data because it holds what is known only once
//! every frame has been computed (statistics, the data's sha256); the prefix,
//! written last, points at it.
//!
//! Integrity is checked in two tiers. Every open checks the cheap things: the
//! magic, the version, the exact file size and the header's own sha256. The
//! data's sha256 (1.6 GB for the default dataset, a few seconds) is checked in
//! full by [`verify`] and on the first open of a file; a successful full check
//! leaves a marker `<file>.verified` holding the file's size, modification
//! time and sha256, and later opens trust the data while these still match.
//! Anything that rewrites the file changes its modification time, so a
//! damaged file is checked again and refused. The sha256 of the whole file,
//! which identifies a dataset across machines, is also written next to it in
//! `<file>.sha256` (the format of `sha256sum`).

use std::fs::{self, File};
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use sha2::{Digest, Sha256};

use crate::dns::{Diagnostics, DnsConfig};

/// First eight bytes of every dataset file.
pub const MAGIC: &[u8; 8] = b"RLFLOWTB";
/// The format this build reads and writes. Bump it on any layout change.
pub const FORMAT_VERSION: u32 = 1;
/// Offset of the data: one page, so that f32 frames are aligned in the mmap.
pub const DATA_OFFSET: u64 = 4096;
const PREFIX_LEN: usize = 128;
/// Names of the stored fields, in their interleaved order: the stream
/// function alone (see [`crate::flow::turb`] for why).
pub const FIELDS: [&str; 1] = ["psi"];

/// A record format this container holds: its magic, version and name. The
/// TURB record is [`TURB_FORMAT`]; the 3D record (`rlflow-flow`'s
/// `turb3d`) has its own, in the same layout with its own JSON header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Format {
    pub magic: &'static [u8; 8],
    pub version: u32,
    /// What a file of the format is, for error messages ("TURB dataset").
    pub name: &'static str,
}

/// The TURB record's format.
pub const TURB_FORMAT: Format = Format { magic: MAGIC, version: FORMAT_VERSION, name: "TURB dataset" };

/// Why a dataset cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot access {path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error("{path} is not an rlflow {what} (bad magic)")]
    NotADataset { path: PathBuf, what: &'static str },
    #[error("{path} has format version {found} but this build reads version {expected}; delete it to regenerate")]
    Version { path: PathBuf, found: u32, expected: u32 },
    #[error("{path} is truncated or damaged: {found} bytes, expected {expected}; delete it to regenerate")]
    Size { path: PathBuf, found: u64, expected: u64 },
    #[error("{path} is damaged: the sha256 of its {what} does not match; delete it to regenerate")]
    Checksum { path: PathBuf, what: &'static str },
    #[error("{path} has a bad header: {why}")]
    Header { path: PathBuf, why: String },
    #[error("cannot generate the TURB dataset: {0}")]
    Generate(String),
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

/// Exact spectral values of the fields at one point of one frame, kept in the
/// file so that interpolation can be judged against the truth at any time.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Probe {
    pub frame: usize,
    pub x: f64,
    pub z: f64,
    /// `[u_x, u_z, ∂x u_x, ∂x u_z, ∂z u_x]`.
    pub values: [f64; 5],
}

/// Everything a reader needs to know about a dataset, stored as JSON.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Header {
    /// Always `"rlflow-turb"`.
    pub format: String,
    pub version: u32,
    /// Field names, in their interleaved order ([`FIELDS`]).
    pub fields: Vec<String>,
    /// Human-readable description of the data layout.
    pub layout: String,
    /// Stored points per direction (the solver's grid, subsampled).
    pub grid: usize,
    pub frames: usize,
    /// Time between frames; frame `k` is at flow time `k · frame_dt`.
    pub frame_dt: f64,
    /// Simulated time before frame 0 (spin-up to stationarity).
    pub spinup_time: f64,
    /// The solver's parameters, including its grid and seed.
    pub dns: DnsConfig,
    /// sha256 of the data section, hex.
    pub data_sha256: String,
    /// Per-frame `u_rms`, from the spectrum at the solver's resolution.
    pub frame_u_rms: Vec<f64>,
    /// Per-frame `ω_rms`, likewise.
    pub frame_omega_rms: Vec<f64>,
    /// Energy and enstrophy during the spin-up.
    pub spinup: Vec<Diagnostics>,
    /// Time-averaged energy spectrum over the record, unit shells `k = 0, 1, …`.
    pub spectrum: Vec<f64>,
    pub probes: Vec<Probe>,
    /// The program that wrote the file.
    pub generator: String,
    pub solver_steps: usize,
    // No wall time or date: the same configuration on the same machine must
    // give the same file, sha256 included (files of the first release carry
    // a `wall_s` field, which readers ignore).
}

impl Header {
    /// Values per stored frame.
    pub fn frame_len(&self) -> usize {
        self.grid * self.grid * self.fields.len()
    }

    pub fn data_len(&self) -> u64 {
        (self.frames * self.frame_len() * 4) as u64
    }
}

/// The fixed-size binary prefix.
#[derive(Debug, Clone, PartialEq)]
struct Prefix {
    version: u32,
    fields: u32,
    data_offset: u64,
    data_len: u64,
    header_offset: u64,
    header_len: u64,
    header_sha: [u8; 32],
    data_sha: [u8; 32],
}

impl Prefix {
    fn encode(&self, format: Format) -> [u8; PREFIX_LEN] {
        let mut b = [0u8; PREFIX_LEN];
        b[0..8].copy_from_slice(format.magic);
        b[8..12].copy_from_slice(&self.version.to_le_bytes());
        b[12..16].copy_from_slice(&self.fields.to_le_bytes());
        b[16..24].copy_from_slice(&self.data_offset.to_le_bytes());
        b[24..32].copy_from_slice(&self.data_len.to_le_bytes());
        b[32..40].copy_from_slice(&self.header_offset.to_le_bytes());
        b[40..48].copy_from_slice(&self.header_len.to_le_bytes());
        b[48..80].copy_from_slice(&self.header_sha);
        b[80..112].copy_from_slice(&self.data_sha);
        b
    }

    fn decode(path: &Path, b: &[u8; PREFIX_LEN], format: Format) -> Result<Self, DatasetError> {
        if &b[0..8] != format.magic {
            return Err(DatasetError::NotADataset { path: path.to_path_buf(), what: format.name });
        }
        let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap());
        let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
        let version = u32_at(8);
        if version != format.version {
            return Err(DatasetError::Version { path: path.to_path_buf(), found: version, expected: format.version });
        }
        Ok(Prefix {
            version,
            fields: u32_at(12),
            data_offset: u64_at(16),
            data_len: u64_at(24),
            header_offset: u64_at(32),
            header_len: u64_at(40),
            header_sha: b[48..80].try_into().unwrap(),
            data_sha: b[80..112].try_into().unwrap(),
        })
    }
}

/// Lower-case hex of a digest.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Streams frames into a temporary file and moves it into place when done,
/// so that a dataset path never holds a partial file.
pub struct Writer {
    format: Format,
    path: PathBuf,
    tmp: PathBuf,
    /// `None` once finished.
    out: Option<BufWriter<File>>,
    data_hash: Sha256,
    frame_len: usize,
    frames: usize,
    bytes: Vec<u8>,
}

impl Writer {
    /// Start writing the TURB dataset that will live at `path`, with frames
    /// of `frame_len` f32 values.
    pub fn create(path: &Path, frame_len: usize) -> Result<Self, DatasetError> {
        Self::create_format(path, frame_len, TURB_FORMAT)
    }

    /// Start writing a record of `format` at `path`.
    pub fn create_format(path: &Path, frame_len: usize, format: Format) -> Result<Self, DatasetError> {
        let dir = path.parent().unwrap_or(Path::new("."));
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        let nanos = std::time::SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        remove_abandoned_temporaries(dir, &name);
        let tmp = dir.join(format!(".{name}.tmp-{}-{nanos}", std::process::id()));
        let file = File::create(&tmp).map_err(io_err(&tmp))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        out.write_all(&[0u8; DATA_OFFSET as usize]).map_err(io_err(&tmp))?;
        Ok(Self {
            format,
            path: path.to_path_buf(),
            tmp,
            out: Some(out),
            data_hash: Sha256::new(),
            frame_len,
            frames: 0,
            bytes: Vec::with_capacity(frame_len * 4),
        })
    }

    /// Append one frame (`frame_len` values).
    pub fn push_frame(&mut self, frame: &[f32]) -> Result<(), DatasetError> {
        assert_eq!(frame.len(), self.frame_len, "frame of the wrong length");
        self.bytes.clear();
        for v in frame {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.data_hash.update(&self.bytes);
        self.out.as_mut().expect("writer already finished").write_all(&self.bytes).map_err(io_err(&self.tmp))?;
        self.frames += 1;
        Ok(())
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Write the header and the prefix, sync, and rename into place; write the
    /// `.sha256` sidecar and the verified marker. Returns the whole file's sha256.
    pub fn finish(self, mut header: Header) -> Result<String, DatasetError> {
        assert_eq!(header.frames, self.frames, "header frame count differs from the frames written");
        assert_eq!(header.frame_len(), self.frame_len, "header grid differs from the frames written");
        let fields = header.fields.len() as u32;
        self.finish_json(fields, |data_sha| {
            header.data_sha256 = data_sha.to_string();
            serde_json::to_vec(&header).map_err(|e| DatasetError::Generate(e.to_string()))
        })
    }

    /// [`Self::finish`] for any format: `json` makes the header from the
    /// data's sha256 (hex), `fields` is the values per point.
    pub fn finish_json(
        mut self,
        fields: u32,
        json: impl FnOnce(&str) -> Result<Vec<u8>, DatasetError>,
    ) -> Result<String, DatasetError> {
        let tmp = self.tmp.clone();
        let result = (|| {
            let data_sha: [u8; 32] = std::mem::take(&mut self.data_hash).finalize().into();
            let json = json(&hex(&data_sha))?;
            let header_sha: [u8; 32] = Sha256::digest(&json).into();
            let mut out = self.out.take().expect("writer already finished");
            out.write_all(&json).map_err(io_err(&tmp))?;
            let data_len = (self.frames * self.frame_len * 4) as u64;
            let prefix = Prefix {
                version: self.format.version,
                fields,
                data_offset: DATA_OFFSET,
                data_len,
                header_offset: DATA_OFFSET + data_len,
                header_len: json.len() as u64,
                header_sha,
                data_sha,
            };
            let mut file =
                out.into_inner().map_err(|e| DatasetError::Io { path: tmp.clone(), source: e.into_error() })?;
            file.seek(SeekFrom::Start(0)).map_err(io_err(&tmp))?;
            file.write_all(&prefix.encode(self.format)).map_err(io_err(&tmp))?;
            file.sync_all().map_err(io_err(&tmp))?;
            drop(file);
            // Hash what is on disk, not what we meant to write.
            let (file_sha, _) = hash_file(&tmp, DATA_OFFSET, data_len)?;
            fs::rename(&tmp, &self.path).map_err(io_err(&self.path))?;
            write_atomic(&sidecar_path(&self.path), format!("{file_sha}  {}\n", file_name(&self.path)).as_bytes())?;
            write_marker(&self.path, &file_sha)?;
            Ok(file_sha)
        })();
        if result.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        result
    }
}

/// Remove the temporary files of earlier writers of `name` in `dir` whose
/// process is gone (killed mid-generation: `Drop` never ran). A record's
/// temporary file is gigabytes, and nothing else would ever remove it. Only
/// where a process's liveness can be read (`/proc`); elsewhere nothing is
/// removed.
fn remove_abandoned_temporaries(dir: &Path, name: &str) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let prefix = format!(".{name}.tmp-");
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&prefix) else { continue };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else { continue };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = fs::remove_file(entry.path());
        }
    }
}

impl Drop for Writer {
    fn drop(&mut self) {
        // An abandoned writer leaves no temporary file behind (after a
        // successful finish the file has been renamed and this is a no-op).
        let _ = fs::remove_file(&self.tmp);
    }
}

fn file_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// `<file>.sha256`: the whole file's sha256, in `sha256sum` format.
pub fn sidecar_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".sha256");
    PathBuf::from(s)
}

fn marker_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".verified");
    PathBuf::from(s)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".tmp-{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    fs::rename(&tmp, path).map_err(io_err(path))
}

/// The file's size and modification time, the identity a marker vouches for.
fn stamp(path: &Path) -> Result<(u64, u128), DatasetError> {
    let meta = fs::metadata(path).map_err(io_err(path))?;
    let mtime = meta.modified().ok().and_then(|t| t.duration_since(UNIX_EPOCH).ok()).map(|d| d.as_nanos()).unwrap_or(0);
    Ok((meta.len(), mtime))
}

fn write_marker(path: &Path, file_sha: &str) -> Result<(), DatasetError> {
    let (len, mtime) = stamp(path)?;
    write_atomic(&marker_path(path), format!("{file_sha} {len} {mtime}\n").as_bytes())
}

/// The sha256 a valid marker vouches for, if the file is unchanged since.
fn trusted_sha(path: &Path) -> Option<String> {
    let text = fs::read_to_string(marker_path(path)).ok()?;
    let mut parts = text.split_whitespace();
    let (sha, len, mtime) = (parts.next()?, parts.next()?.parse::<u64>().ok()?, parts.next()?.parse::<u128>().ok()?);
    (stamp(path).ok()? == (len, mtime)).then(|| sha.to_string())
}

/// sha256 of the whole file and of its data section, in one pass.
fn hash_file(path: &Path, data_offset: u64, data_len: u64) -> Result<(String, [u8; 32]), DatasetError> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let (mut whole, mut data) = (Sha256::new(), Sha256::new());
    let mut buf = vec![0u8; 1 << 20];
    let mut pos = 0u64;
    let (d0, d1) = (data_offset, data_offset + data_len);
    loop {
        let n = f.read(&mut buf).map_err(io_err(path))?;
        if n == 0 {
            break;
        }
        let chunk = &buf[..n];
        whole.update(chunk);
        let (a, b) = (pos.max(d0), (pos + n as u64).min(d1));
        if a < b {
            data.update(&chunk[(a - pos) as usize..(b - pos) as usize]);
        }
        pos += n as u64;
    }
    Ok((hex(&whole.finalize()), data.finalize().into()))
}

/// A dataset file whose prefix and header have been checked.
#[derive(Debug, Clone)]
pub struct Checked {
    pub header: Header,
    pub data_offset: u64,
    pub data_len: u64,
    data_sha: [u8; 32],
}

/// A record of any [`Format`] whose prefix, size and header checksum have
/// been checked; its header is still JSON bytes for the format to parse.
#[derive(Debug, Clone)]
pub struct RawChecked {
    pub json: Vec<u8>,
    /// Values per point, as the prefix records them.
    pub fields: u32,
    pub data_offset: u64,
    pub data_len: u64,
    data_sha: [u8; 32],
}

impl RawChecked {
    /// The data's sha256 as the prefix records it (hex).
    pub fn data_sha256(&self) -> String {
        hex(&self.data_sha)
    }
}

/// The cheap checks of any format: magic, version, size, header checksum.
pub fn check_raw(path: &Path, format: Format) -> Result<RawChecked, DatasetError> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let len = f.metadata().map_err(io_err(path))?.len();
    let mut b = [0u8; PREFIX_LEN];
    if len < PREFIX_LEN as u64 {
        // Too short to even hold a prefix: say what it is if the magic is there.
        let mut head = Vec::new();
        f.read_to_end(&mut head).map_err(io_err(path))?;
        if head.len() >= 8 && &head[..8] == format.magic {
            return Err(DatasetError::Size { path: path.to_path_buf(), found: len, expected: DATA_OFFSET });
        }
        return Err(DatasetError::NotADataset { path: path.to_path_buf(), what: format.name });
    }
    f.read_exact(&mut b).map_err(io_err(path))?;
    let p = Prefix::decode(path, &b, format)?;
    let expected = p.header_offset.saturating_add(p.header_len);
    if p.data_offset != DATA_OFFSET || p.header_offset != p.data_offset.saturating_add(p.data_len) || p.header_len == 0
    {
        // The sizes it records are themselves wrong (a write that never
        // finished its prefix): there is no expected size to report.
        return Err(DatasetError::Header {
            path: path.to_path_buf(),
            why: format!(
                "its prefix is damaged or was never completed (data at byte {}, {} bytes of header at byte {}, in a file of {len} bytes); delete it to regenerate",
                p.data_offset, p.header_len, p.header_offset
            ),
        });
    }
    if len != expected {
        return Err(DatasetError::Size { path: path.to_path_buf(), found: len, expected });
    }
    let mut json = vec![0u8; p.header_len as usize];
    f.seek(SeekFrom::Start(p.header_offset)).map_err(io_err(path))?;
    f.read_exact(&mut json).map_err(io_err(path))?;
    if <[u8; 32]>::from(Sha256::digest(&json)) != p.header_sha {
        return Err(DatasetError::Checksum { path: path.to_path_buf(), what: "header" });
    }
    Ok(RawChecked { json, fields: p.fields, data_offset: p.data_offset, data_len: p.data_len, data_sha: p.data_sha })
}

/// The cheap checks of every open of a TURB dataset: magic, version, size,
/// header checksum, and the header's own consistency.
pub fn check_cheap(path: &Path) -> Result<Checked, DatasetError> {
    let raw = check_raw(path, TURB_FORMAT)?;
    let header: Header = serde_json::from_slice(&raw.json)
        .map_err(|e| DatasetError::Header { path: path.to_path_buf(), why: e.to_string() })?;
    let bad = |why: String| Err(DatasetError::Header { path: path.to_path_buf(), why });
    if header.format != "rlflow-turb" || header.version != FORMAT_VERSION {
        return bad(format!("format {:?} version {}", header.format, header.version));
    }
    if header.fields.len() != raw.fields as usize || header.fields != FIELDS {
        return bad(format!("fields {:?}, expected {:?}", header.fields, FIELDS));
    }
    if header.frames < 2 || header.grid < 4 || header.frame_dt.is_nan() || header.frame_dt <= 0.0 {
        return bad(format!("{} frames of {}² points every {}", header.frames, header.grid, header.frame_dt));
    }
    if header.data_len() != raw.data_len {
        return bad(format!("{} data bytes for {} frames of {}²", raw.data_len, header.frames, header.grid));
    }
    if header.data_sha256 != hex(&raw.data_sha) {
        return bad("its data sha256 differs from the prefix's".into());
    }
    Ok(Checked { header, data_offset: raw.data_offset, data_len: raw.data_len, data_sha: raw.data_sha })
}

/// The data's and the whole file's sha256 against what the file (and its
/// `.sha256` sidecar, if present) records; on success the verified marker.
fn verify_data(path: &Path, data_offset: u64, data_len: u64, recorded: &[u8; 32]) -> Result<String, DatasetError> {
    let (file_sha, data_sha) = hash_file(path, data_offset, data_len)?;
    if &data_sha != recorded {
        return Err(DatasetError::Checksum { path: path.to_path_buf(), what: "data" });
    }
    if let Some(recorded) = recorded_sha256(path) {
        if recorded != file_sha {
            return Err(DatasetError::Checksum { path: path.to_path_buf(), what: "file (per its .sha256)" });
        }
    }
    let _ = write_marker(path, &file_sha);
    Ok(file_sha)
}

/// Full verification: the cheap checks, then the sha256 of the data and of the
/// whole file (and, if present, the `.sha256` sidecar). On success, writes the
/// verified marker (best effort: a read-only directory is fine) and returns the
/// whole file's sha256.
pub fn verify(path: &Path) -> Result<String, DatasetError> {
    let c = check_cheap(path)?;
    verify_data(path, c.data_offset, c.data_len, &c.data_sha)
}

/// [`verify`] for a record of any format (its header unparsed).
pub fn verify_format(path: &Path, format: Format) -> Result<String, DatasetError> {
    let c = check_raw(path, format)?;
    verify_data(path, c.data_offset, c.data_len, &c.data_sha)
}

/// The sha256 recorded in the `.sha256` sidecar, if there is one.
pub fn recorded_sha256(path: &Path) -> Option<String> {
    let text = fs::read_to_string(sidecar_path(path)).ok()?;
    let sha = text.split_whitespace().next()?;
    (sha.len() == 64 && sha.bytes().all(|b| b.is_ascii_hexdigit())).then(|| sha.to_ascii_lowercase())
}

/// Open for reading: the cheap checks always, the full ones unless a marker
/// vouches for this exact file. Returns the checked header and the file's sha256.
pub fn open_checked(path: &Path) -> Result<(Checked, String), DatasetError> {
    let c = check_cheap(path)?;
    let sha = match trusted_sha(path) {
        Some(sha) => sha,
        None => verify_data(path, c.data_offset, c.data_len, &c.data_sha)?,
    };
    Ok((c, sha))
}

/// [`open_checked`] for a record of any format.
pub fn open_checked_format(path: &Path, format: Format) -> Result<(RawChecked, String), DatasetError> {
    let c = check_raw(path, format)?;
    let sha = match trusted_sha(path) {
        Some(sha) => sha,
        None => verify_data(path, c.data_offset, c.data_len, &c.data_sha)?,
    };
    Ok((c, sha))
}

/// A checked record's data, memory-mapped: what a flow reads its frames
/// from, whatever the format. Records are never modified in place (they are
/// written to a temporary file and renamed), so the mapping does not change
/// under a reader.
pub struct Mapped {
    path: PathBuf,
    sha256: String,
    mmap: memmap2::Mmap,
    data_offset: usize,
    data_len: usize,
}

impl std::fmt::Debug for Mapped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mapped").field("path", &self.path).field("sha256", &self.sha256).finish()
    }
}

impl Mapped {
    /// Map the data section `[data_offset, data_offset + data_len)` of the
    /// checked file at `path` (whose sha256 is `sha256`) as f32 values.
    pub fn map(path: &Path, sha256: String, data_offset: u64, data_len: u64) -> Result<Self, DatasetError> {
        let bad = |why: String| DatasetError::Header { path: path.to_path_buf(), why };
        if cfg!(target_endian = "big") {
            return Err(bad("little-endian data on a big-endian machine".into()));
        }
        let file = File::open(path).map_err(io_err(path))?;
        // SAFETY: read-only, and records are never modified in place (see above).
        let mmap = unsafe { memmap2::Mmap::map(&file) }.map_err(io_err(path))?;
        let (data_offset, data_len) = (data_offset as usize, data_len as usize);
        if mmap.len() < data_offset + data_len {
            return Err(bad(format!("{} bytes mapped, the data ends at {}", mmap.len(), data_offset + data_len)));
        }
        // Cast once here so that a misaligned mapping fails at open, not in a kernel.
        bytemuck::try_cast_slice::<u8, f32>(&mmap[data_offset..data_offset + data_len])
            .map_err(|e| bad(format!("cannot map the data: {e}")))?;
        Ok(Self { path: path.to_path_buf(), sha256, mmap, data_offset, data_len })
    }

    /// The data, as the f32 values it holds.
    #[inline]
    pub fn data(&self) -> &[f32] {
        // Checked at `map`; the mapping does not move.
        bytemuck::cast_slice(&self.mmap[self.data_offset..self.data_offset + self.data_len])
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// sha256 of the whole file: what identifies a record across machines.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }
}

#[cfg(any(test, feature = "testing"))]
#[doc(hidden)]
pub mod testing {
    //! Small datasets in fresh temporary directories, for this crate's
    //! tests and (with the `testing` feature) the flows crate's.
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;

    /// A fresh, empty directory under the system's temporary directory.
    pub fn temp_dir(tag: &str) -> PathBuf {
        static COUNT: AtomicUsize = AtomicUsize::new(0);
        let d = std::env::temp_dir().join(format!(
            "rlflow-test-{tag}-{}-{}",
            std::process::id(),
            COUNT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    pub fn header(grid: usize, frames: usize) -> Header {
        Header {
            format: "rlflow-turb".into(),
            version: FORMAT_VERSION,
            fields: FIELDS.iter().map(|s| s.to_string()).collect(),
            layout: "test".into(),
            grid,
            frames,
            frame_dt: 0.01,
            spinup_time: 0.0,
            dns: DnsConfig { n: grid, ..DnsConfig::default() },
            data_sha256: String::new(),
            frame_u_rms: vec![1.0; frames],
            frame_omega_rms: vec![1.0; frames],
            spinup: vec![],
            spectrum: vec![],
            probes: vec![],
            generator: "test".into(),
            solver_steps: 0,
        }
    }

    /// A dataset with `ψ = (1 + f) sin z + 0.5 cos x` in frame `f`, so that
    /// `u_x = (1 + f) cos z` and `u_z = 0.5 sin x`.
    pub fn write_small(path: &Path, grid: usize, frames: usize) -> String {
        let h = header(grid, frames);
        let mut w = Writer::create(path, h.frame_len()).unwrap();
        let step = std::f64::consts::TAU / grid as f64;
        for f in 0..frames {
            let frame: Vec<f32> = (0..h.frame_len())
                .map(|p| {
                    let (x, z) = ((p % grid) as f64 * step, (p / grid) as f64 * step);
                    ((1.0 + f as f64) * z.sin() + 0.5 * x.cos()) as f32
                })
                .collect();
            w.push_frame(&frame).unwrap();
        }
        w.finish(h).unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;

    fn flip_byte(path: &Path, offset: u64) {
        let mut bytes = fs::read(path).unwrap();
        bytes[offset as usize] ^= 0x5a;
        fs::write(path, bytes).unwrap();
    }

    #[test]
    fn a_writer_removes_the_temporaries_of_dead_writers_only() {
        let dir = testing::temp_dir("abandoned");
        let path = dir.join("rec.rlfturb");
        // pid 4194305 is above Linux's largest pid_max: never a live process.
        let dead = dir.join(".rec.rlfturb.tmp-4194305-1");
        let live = dir.join(format!(".rec.rlfturb.tmp-{}-1", std::process::id()));
        let other = dir.join(".other.rlfturb.tmp-4194305-1");
        for f in [&dead, &live, &other] {
            fs::write(f, b"partial").unwrap();
        }
        let w = Writer::create(&path, 4).unwrap();
        drop(w);
        if Path::new("/proc/self").exists() {
            assert!(!dead.exists(), "the dead writer's temporary stays");
        }
        assert!(live.exists() && other.exists(), "a live writer's or another record's temporary was removed");
    }

    #[test]
    fn a_written_file_opens_and_its_sha_is_recorded() {
        let dir = temp_dir("ok");
        let path = dir.join("d.bin");
        let sha = write_small(&path, 8, 3);
        let (c, sha_open) = open_checked(&path).unwrap();
        assert_eq!(sha, sha_open);
        assert_eq!(recorded_sha256(&path).as_deref(), Some(sha.as_str()));
        assert_eq!((c.header.grid, c.header.frames), (8, 3));
        assert_eq!(verify(&path).unwrap(), sha);
        // No temporary file is left behind.
        let names: Vec<_> = fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 3, "{names:?}");
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_damaged_data_byte_is_refused() {
        let dir = temp_dir("damaged");
        let path = dir.join("d.bin");
        write_small(&path, 8, 3);
        open_checked(&path).unwrap();
        flip_byte(&path, DATA_OFFSET + 100);
        let e = open_checked(&path).unwrap_err();
        assert!(matches!(e, DatasetError::Checksum { what: "data", .. }), "{e}");
        assert!(e.to_string().contains("damaged"), "{e}");
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_damaged_header_is_refused_by_the_cheap_check() {
        let dir = temp_dir("header");
        let path = dir.join("d.bin");
        write_small(&path, 8, 3);
        let len = fs::metadata(&path).unwrap().len();
        flip_byte(&path, len - 10);
        let e = check_cheap(&path).unwrap_err();
        assert!(matches!(e, DatasetError::Checksum { what: "header", .. }), "{e}");
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_truncated_file_is_refused() {
        let dir = temp_dir("truncated");
        let path = dir.join("d.bin");
        write_small(&path, 8, 3);
        let len = fs::metadata(&path).unwrap().len();
        for cut in [len - 1, DATA_OFFSET + 50, 64] {
            let f = fs::OpenOptions::new().write(true).open(&path).unwrap();
            f.set_len(cut).unwrap();
            drop(f);
            let e = open_checked(&path).unwrap_err();
            assert!(matches!(e, DatasetError::Size { .. }), "cut at {cut}: {e}");
            assert!(e.to_string().contains("truncated"), "{e}");
        }
        // A file whose prefix was never filled in (magic, then zeros) names
        // no size it cannot know.
        let mut zeros = vec![0u8; 512];
        zeros[..8].copy_from_slice(MAGIC);
        zeros[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
        fs::write(&path, &zeros).unwrap();
        let e = open_checked(&path).unwrap_err().to_string();
        assert!(e.contains("never completed") && e.contains("512 bytes") && !e.contains("expected 0"), "{e}");
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_wrong_version_or_foreign_file_is_refused() {
        let dir = temp_dir("version");
        let path = dir.join("d.bin");
        write_small(&path, 8, 3);
        let mut bytes = fs::read(&path).unwrap();
        bytes[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        fs::write(&path, &bytes).unwrap();
        let e = open_checked(&path).unwrap_err();
        assert!(matches!(e, DatasetError::Version { found, .. } if found == FORMAT_VERSION + 1), "{e}");
        fs::write(&path, b"definitely not a dataset, just some text").unwrap();
        assert!(matches!(open_checked(&path).unwrap_err(), DatasetError::NotADataset { .. }));
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_file_that_disagrees_with_its_sidecar_is_refused() {
        let dir = temp_dir("sidecar");
        let path = dir.join("d.bin");
        write_small(&path, 8, 3);
        fs::write(sidecar_path(&path), format!("{}  d.bin\n", "0".repeat(64))).unwrap();
        let e = verify(&path).unwrap_err();
        assert!(matches!(e, DatasetError::Checksum { .. }), "{e}");
        fs::remove_dir_all(dir).unwrap();
    }
}
