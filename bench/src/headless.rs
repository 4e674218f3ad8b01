//! Process set-up for machines without a display session (CI, SSH, containers).
//!
//! Mesa's Vulkan package installs an implicit layer, `VK_LAYER_MESA_device_select`, that on
//! every Vulkan instance with the Wayland surface extension enabled (wgpu enables every surface
//! extension the loader offers) connects to the Wayland compositor to find the display's GPU.
//! Without a session, libwayland then prints "error: XDG_RUNTIME_DIR is invalid or not set in
//! the environment." twice for every camera the harness opens (six lines in a default run, one
//! camera per world), though nothing is wrong: the camera renders off-screen and needs no
//! display. The layer's own switch, `NODEVICE_SELECT=1`, turns it off; wgpu still picks the
//! adapter by its power preference. Set here, in the binary, rather than where `sim` opens the
//! device: by then other threads exist, and the environment can only be written soundly before.

use std::path::Path;

/// Sets `NODEVICE_SELECT=1` when there is no usable `XDG_RUNTIME_DIR` (so no Wayland session)
/// and the user has not set `NODEVICE_SELECT` either way. Call first thing in `main`, before
/// any thread exists.
#[allow(unsafe_code)]
pub fn quiet_vulkan_device_select() {
    let session = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|dir| Path::new(&dir).is_dir());
    if !session && std::env::var_os("NODEVICE_SELECT").is_none() {
        // SAFETY: called at the start of `main`, before any other thread exists, so nothing
        // reads or writes the environment at the same time.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}
