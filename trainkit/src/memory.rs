//! What a training step holds in memory, and what this process may hold: a configuration read
//! from a file (a recipe, a checkpoint, a dataset's image side) is checked against the machine
//! before a network is built, so too large a step is an error that names its size instead of an
//! allocation failure that aborts.

use crate::TrainError;

/// Bytes this process may hold: the smaller of its address-space limit (`ulimit -v`) and the
/// machine's memory, read from `/proc`; `None` where neither can be read.
pub fn memory_budget() -> Option<u64> {
    let limit = std::fs::read_to_string("/proc/self/limits").ok().and_then(|text| address_space_limit(&text));
    let total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|text| memory_total(&text));
    match (limit, total) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// The soft "Max address space" of a `/proc/self/limits` text, bytes (`None` when unlimited).
fn address_space_limit(limits: &str) -> Option<u64> {
    let line = limits.lines().find(|l| l.starts_with("Max address space"))?;
    line["Max address space".len()..].split_whitespace().next()?.parse().ok()
}

/// `MemTotal` of a `/proc/meminfo` text, bytes.
fn memory_total(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// Values one image of side `size` leaves for the backward pass through stride-2 4×4
/// convolutions of `channels`: the input (and its gradient), and each layer's output before and
/// after its activation and its unfolded input.
pub fn strided_conv_activations(size: usize, channels: &[usize]) -> f64 {
    let (mut side, mut cin) = (size as f64, 3.0);
    let mut values = 2.0 * cin * side * side;
    for &c in channels {
        side /= 2.0;
        let pixels = side * side;
        values += 2.0 * c as f64 * pixels + 16.0 * cin * pixels;
        cin = c as f64;
    }
    values
}

/// About the peak bytes of one training step of a network of `parameters` whose step keeps
/// `activations` values (the batch's, e.g. from [`strided_conv_activations`]): the parameters
/// with their gradients and Adam's two moments, the activations half again for the backward
/// pass, f32 throughout (figured in `f64`, so no size can overflow on the way).
pub fn training_step_bytes(parameters: usize, activations: f64) -> f64 {
    4.0 * (4.0 * parameters as f64 + 1.5 * activations)
}

/// The share of the budget a step may take: the rest is the process's own (the binary, the
/// datasets' buffers, the allocator's slack, what address-space limits count beside the heap).
const STEP_SHARE: f64 = 0.75;

/// Errors unless a training step of about `bytes` (see the networks' `training_step_bytes`)
/// fits in three quarters of [`memory_budget`]; passes where no budget can be read.
pub fn check_step_memory(what: &str, bytes: f64) -> Result<(), TrainError> {
    check_step_memory_within(what, bytes, memory_budget())
}

fn check_step_memory_within(what: &str, bytes: f64, budget: Option<u64>) -> Result<(), TrainError> {
    let Some(budget) = budget else { return Ok(()) };
    if bytes > STEP_SHARE * budget as f64 {
        return Err(TrainError::Config(format!(
            "a training step of {what} needs about {:.1} GiB, past the {:.1} GiB this process may use: lower \
             the batch or the image size",
            bytes / (1u64 << 30) as f64,
            STEP_SHARE * budget as f64 / (1u64 << 30) as f64
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_and_meminfo_are_read_as_the_kernel_writes_them() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units     \n\
                      Max stack size            8388608              unlimited            bytes     \n\
                      Max address space         6144000000           unlimited            bytes     \n";
        assert_eq!(address_space_limit(limits), Some(6_144_000_000));
        let unlimited = "Max address space         unlimited            unlimited            bytes     \n";
        assert_eq!(address_space_limit(unlimited), None);
        let meminfo = "MemTotal:       24576000 kB\nMemFree:        1000 kB\n";
        assert_eq!(memory_total(meminfo), Some(24_576_000 * 1024));
        assert_eq!(memory_total("nothing here"), None);
    }

    #[test]
    fn a_step_past_three_quarters_of_the_budget_is_refused() {
        let gib = (1u64 << 30) as f64;
        assert!(check_step_memory_within("BPNet", 2.9 * gib, Some(4 << 30)).is_ok());
        let err = check_step_memory_within("BPNet", 3.1 * gib, Some(4 << 30)).unwrap_err().to_string();
        assert!(err.contains("about 3.1 GiB, past the 3.0 GiB"), "{err}");
        assert!(check_step_memory_within("BPNet", 1e15, None).is_ok());
        // This machine has some memory, and a step of a petabyte is past it.
        assert!(memory_budget().is_some_and(|b| b > 1 << 20));
        assert!(check_step_memory("BPNet", 1e15).is_err());
    }
}
