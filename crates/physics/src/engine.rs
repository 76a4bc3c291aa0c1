//! MuJoCo through its C API (Todorov, Erez, Tassa, "MuJoCo: A physics engine for model-based
//! control", IROS 2012), opened at run time so that the project builds and runs without it and
//! only the physics judge needs it.
//!
//! The binding is hand-written over the fourteen functions the judge calls (`mujoco.h` of
//! MuJoCo 4.2): loading an MJCF file, making and resetting data, stepping, and the state, name
//! and distance queries. No struct of MuJoCo's is read field by field: the state goes through
//! `mj_getState`/`mj_setState` (positions, velocities, controls, mocap poses), so the binding
//! does not depend on the layout of `mjModel` or `mjData`.
//!
//! The library is found at `$MUJOCO_LIB`, else as `libmujoco.so.4.2.0` / `libmujoco.so` on the
//! loader's path, else in the `mujoco/` folder of a Python site-packages (where PyPI's
//! `mujoco-core` wheel puts it).

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::error::PhysicsError;

/// The MuJoCo version the binding is written against (`mjVERSION_HEADER` of 4.2.0).
pub const MUJOCO_VERSION: c_int = 4_002_000;

/// `mjtState` bits (mjtype.h).
pub const STATE_QPOS: c_int = 1 << 1;
pub const STATE_QVEL: c_int = 1 << 2;
pub const STATE_CTRL: c_int = 1 << 6;
pub const STATE_MOCAP_POS: c_int = 1 << 10;
pub const STATE_MOCAP_QUAT: c_int = 1 << 11;

/// `mjtObj` values (mjtype.h).
const OBJ_BODY: c_int = 1;
const OBJ_GEOM: c_int = 5;

type Model = c_void;
type Data = c_void;

/// The functions of the C API the judge uses.
struct Api {
    _lib: libloading::Library,
    path: PathBuf,
    version: unsafe extern "C" fn() -> c_int,
    load_xml: unsafe extern "C" fn(*const c_char, *const c_void, *mut c_char, c_int) -> *mut Model,
    delete_model: unsafe extern "C" fn(*mut Model),
    make_data: unsafe extern "C" fn(*const Model) -> *mut Data,
    delete_data: unsafe extern "C" fn(*mut Data),
    reset_data: unsafe extern "C" fn(*const Model, *mut Data),
    forward: unsafe extern "C" fn(*const Model, *mut Data),
    step: unsafe extern "C" fn(*const Model, *mut Data),
    state_size: unsafe extern "C" fn(*const Model, c_int) -> c_int,
    get_state: unsafe extern "C" fn(*const Model, *const Data, *mut f64, c_int),
    set_state: unsafe extern "C" fn(*const Model, *mut Data, *const f64, c_int),
    name2id: unsafe extern "C" fn(*const Model, c_int, *const c_char) -> c_int,
    geom_distance:
        unsafe extern "C" fn(*const Model, *mut Data, c_int, c_int, f64, *mut f64) -> f64,
    #[allow(clippy::type_complexity)]
    ray: unsafe extern "C" fn(
        *const Model,
        *const Data,
        *const f64,
        *const f64,
        *const u8,
        bool,
        c_int,
        *mut c_int,
        *mut f64,
    ) -> f64,
}

// SAFETY: the function pointers are plain C functions of a library that is never unloaded;
// MuJoCo's functions are thread-safe for distinct mjModel/mjData.
unsafe impl Send for Api {}
unsafe impl Sync for Api {}

static API: OnceLock<Result<Api, String>> = OnceLock::new();

/// Places a MuJoCo library may be: `$MUJOCO_LIB`, the loader's path, Python site-packages.
fn candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = std::env::var_os("MUJOCO_LIB") {
        out.push(PathBuf::from(p));
        return out;
    }
    out.push(PathBuf::from("libmujoco.so.4.2.0"));
    out.push(PathBuf::from("libmujoco.so"));
    let home = std::env::var_os("HOME").map(PathBuf::from);
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Some(v) = std::env::var_os("VIRTUAL_ENV") {
        roots.push(PathBuf::from(v).join("lib"));
    }
    if let Some(h) = &home {
        roots.push(h.join(".local/lib"));
        if let Ok(rd) = std::fs::read_dir(h.join(".pyenv/versions")) {
            let mut v: Vec<PathBuf> = rd.flatten().map(|e| e.path().join("lib")).collect();
            v.sort();
            roots.extend(v);
        }
    }
    roots.push(PathBuf::from("/usr/local/lib"));
    roots.push(PathBuf::from("/usr/lib"));
    for root in roots {
        let Ok(rd) = std::fs::read_dir(&root) else {
            continue;
        };
        let mut pythons: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("python3"))
            })
            .collect();
        pythons.sort();
        for py in pythons {
            for sub in ["site-packages", "dist-packages"] {
                let p = py.join(sub).join("mujoco/libmujoco.so.4.2.0");
                if p.is_file() {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// Why MuJoCo could not be opened, with what to do about it.
fn missing(tried: &[PathBuf], why: &str) -> String {
    let tried: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
    format!(
        "MuJoCo 4.2 is needed for --physics and was not found ({why}; tried {}): install it with \
         `pip install mujoco-core==4.2.0` and set MUJOCO_LIB to the libmujoco.so.4.2.0 it puts in \
         site-packages/mujoco/, or run `source .ci/mujoco-setup.sh`",
        tried.join(", ")
    )
}

fn open() -> Result<Api, String> {
    let tried = candidates();
    let mut last = String::from("no candidate");
    for path in &tried {
        // SAFETY: loading MuJoCo runs no initialiser beyond the C++ runtime's.
        let lib = match unsafe { libloading::Library::new(path) } {
            Ok(l) => l,
            Err(e) => {
                last = e.to_string();
                continue;
            }
        };
        return bind(lib, path.clone()).map_err(|e| format!("{}: {e}", path.display()));
    }
    Err(missing(&tried, &last))
}

fn bind(lib: libloading::Library, path: PathBuf) -> Result<Api, String> {
    macro_rules! sym {
        ($name:literal) => {
            // SAFETY: the symbol's type is the one mujoco.h declares for it.
            *unsafe { lib.get($name) }.map_err(|e| {
                format!(
                    "{} lacks {}: {e}",
                    path.display(),
                    String::from_utf8_lossy($name)
                )
            })?
        };
    }
    let api = Api {
        version: sym!(b"mj_version"),
        load_xml: sym!(b"mj_loadXML"),
        delete_model: sym!(b"mj_deleteModel"),
        make_data: sym!(b"mj_makeData"),
        delete_data: sym!(b"mj_deleteData"),
        reset_data: sym!(b"mj_resetData"),
        forward: sym!(b"mj_forward"),
        step: sym!(b"mj_step"),
        state_size: sym!(b"mj_stateSize"),
        get_state: sym!(b"mj_getState"),
        set_state: sym!(b"mj_setState"),
        name2id: sym!(b"mj_name2id"),
        geom_distance: sym!(b"mj_geomDistance"),
        ray: sym!(b"mj_ray"),
        path: path.clone(),
        _lib: lib,
    };
    // SAFETY: mj_version takes nothing and returns an int.
    let v = unsafe { (api.version)() };
    if v / 1000 != MUJOCO_VERSION / 1000 {
        return Err(format!(
            "this is MuJoCo {}.{}.{}; the judge is written for 4.2 (pip install mujoco-core==4.2.0)",
            v / 1_000_000,
            v / 1000 % 1000,
            v % 1000
        ));
    }
    Ok(api)
}

fn api() -> Result<&'static Api, PhysicsError> {
    API.get_or_init(open)
        .as_ref()
        .map_err(|m| PhysicsError::Missing(m.clone()))
}

/// Whether MuJoCo can be opened, and from where (for `--help`-style reports and the tests).
pub fn library() -> Result<PathBuf, PhysicsError> {
    api().map(|a| a.path.clone())
}

/// A compiled MuJoCo model with one simulation state.
pub struct Sim {
    api: &'static Api,
    model: *mut Model,
    data: *mut Data,
    nq: usize,
    nv: usize,
    nu: usize,
    nmocap: usize,
}

// SAFETY: a Sim owns its model and data; MuJoCo keeps no thread-local state for them.
unsafe impl Send for Sim {}

impl Sim {
    /// Compiles the MJCF file at `path`.
    pub fn load(path: &Path) -> Result<Sim, PhysicsError> {
        let api = api()?;
        let c =
            CString::new(path.as_os_str().as_encoded_bytes()).map_err(|_| PhysicsError::Load {
                path: path.to_path_buf(),
                message: "the path holds a NUL byte".into(),
            })?;
        let mut err = vec![0 as c_char; 1000];
        // SAFETY: a NUL-terminated path, no VFS, an error buffer of the size given.
        let model = unsafe { (api.load_xml)(c.as_ptr(), std::ptr::null(), err.as_mut_ptr(), 1000) };
        if model.is_null() {
            // SAFETY: MuJoCo writes a NUL-terminated message into the buffer.
            let msg = unsafe { CStr::from_ptr(err.as_ptr()) }
                .to_string_lossy()
                .trim()
                .to_string();
            return Err(PhysicsError::Load {
                path: path.to_path_buf(),
                message: msg,
            });
        }
        // SAFETY: a valid model.
        let data = unsafe { (api.make_data)(model) };
        if data.is_null() {
            // SAFETY: the model was made above and is not used again.
            unsafe { (api.delete_model)(model) };
            return Err(PhysicsError::Load {
                path: path.to_path_buf(),
                message: "mj_makeData failed (out of memory?)".into(),
            });
        }
        // SAFETY: valid model pointer; sizes of single state components.
        let size = |sig| unsafe { (api.state_size)(model, sig) }.max(0) as usize;
        let (nq, nv, nu) = (size(STATE_QPOS), size(STATE_QVEL), size(STATE_CTRL));
        let nmocap = size(STATE_MOCAP_POS) / 3;
        let mut sim = Sim {
            api,
            model,
            data,
            nq,
            nv,
            nu,
            nmocap,
        };
        sim.forward();
        Ok(sim)
    }

    pub fn nq(&self) -> usize {
        self.nq
    }
    pub fn nv(&self) -> usize {
        self.nv
    }
    pub fn nu(&self) -> usize {
        self.nu
    }
    pub fn nmocap(&self) -> usize {
        self.nmocap
    }

    /// Back to the model's initial state.
    pub fn reset(&mut self) {
        // SAFETY: the sim's own model and data.
        unsafe { (self.api.reset_data)(self.model, self.data) };
        self.forward();
    }

    /// Recomputes the derived quantities (poses, contacts) of the current state.
    pub fn forward(&mut self) {
        // SAFETY: the sim's own model and data.
        unsafe { (self.api.forward)(self.model, self.data) };
    }

    /// One time step.
    pub fn step(&mut self) {
        // SAFETY: the sim's own model and data.
        unsafe { (self.api.step)(self.model, self.data) };
    }

    fn len(&self, sig: c_int) -> usize {
        match sig {
            STATE_QPOS => self.nq,
            STATE_QVEL => self.nv,
            STATE_CTRL => self.nu,
            STATE_MOCAP_POS => 3 * self.nmocap,
            STATE_MOCAP_QUAT => 4 * self.nmocap,
            // SAFETY: valid model pointer.
            _ => unsafe { (self.api.state_size)(self.model, sig) }.max(0) as usize,
        }
    }

    /// One state component (`STATE_*`) into `out` (resized).
    pub fn get(&self, sig: c_int, out: &mut Vec<f64>) {
        out.resize(self.len(sig), 0.0);
        // SAFETY: `out` holds exactly mj_stateSize(sig) numbers.
        unsafe { (self.api.get_state)(self.model, self.data, out.as_mut_ptr(), sig) };
    }

    /// Sets one state component; `values` must hold its size.
    pub fn set(&mut self, sig: c_int, values: &[f64]) -> Result<(), PhysicsError> {
        let n = self.len(sig);
        if values.len() != n {
            return Err(PhysicsError::Model(format!(
                "state component {sig:#x} has {n} numbers, {} given",
                values.len()
            )));
        }
        // SAFETY: `values` holds exactly mj_stateSize(sig) numbers.
        unsafe { (self.api.set_state)(self.model, self.data, values.as_ptr(), sig) };
        Ok(())
    }

    /// `qpos` (a copy).
    pub fn qpos(&self) -> Vec<f64> {
        let mut out = Vec::new();
        self.get(STATE_QPOS, &mut out);
        out
    }

    fn id(&self, kind: c_int, name: &str) -> Result<usize, PhysicsError> {
        let c = CString::new(name)
            .map_err(|_| PhysicsError::Model(format!("name {name:?} holds a NUL byte")))?;
        // SAFETY: valid model and a NUL-terminated name.
        let id = unsafe { (self.api.name2id)(self.model, kind, c.as_ptr()) };
        usize::try_from(id).map_err(|_| {
            PhysicsError::Model(format!(
                "the model has no {} named {name:?}",
                if kind == OBJ_GEOM { "geom" } else { "body" }
            ))
        })
    }

    /// Id of the geom `name`.
    pub fn geom(&self, name: &str) -> Result<usize, PhysicsError> {
        self.id(OBJ_GEOM, name)
    }

    /// Id of the body `name`.
    pub fn body(&self, name: &str) -> Result<usize, PhysicsError> {
        self.id(OBJ_BODY, name)
    }

    /// Signed distance between two geoms (negative: penetration), capped at `max`.
    pub fn geom_distance(&mut self, a: usize, b: usize, max: f64) -> f64 {
        // SAFETY: ids from `geom`, valid model and data, no `fromto` output.
        unsafe {
            (self.api.geom_distance)(
                self.model,
                self.data,
                a as c_int,
                b as c_int,
                max,
                std::ptr::null_mut(),
            )
        }
    }
}

impl Sim {
    /// The first geom hit by the ray `from + t * dir` (t >= 0; `dir` unit): distance, geom id
    /// and the surface normal there. `statics`: whether geoms of the world body (the table)
    /// count.
    pub fn ray(
        &self,
        from: [f64; 3],
        dir: [f64; 3],
        statics: bool,
    ) -> Option<(f64, usize, [f64; 3])> {
        let mut geom: c_int = -1;
        let mut normal = [0.0f64; 3];
        // SAFETY: three-number arrays as mj_ray reads and writes them; no group filter.
        let t = unsafe {
            (self.api.ray)(
                self.model,
                self.data,
                from.as_ptr(),
                dir.as_ptr(),
                std::ptr::null(),
                statics,
                -1,
                &mut geom,
                normal.as_mut_ptr(),
            )
        };
        (t >= 0.0 && geom >= 0).then_some((t, geom as usize, normal))
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        // SAFETY: made in `load`, freed once here.
        unsafe {
            (self.api.delete_data)(self.data);
            (self.api.delete_model)(self.model);
        }
    }
}
