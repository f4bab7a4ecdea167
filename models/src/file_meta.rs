//! The JSON metadata ndap's safetensors files carry (demonstration sets,
//! policies, dynamics models): one string under a key of the header.

use safetensors::SafeTensors;

/// The JSON text stored under `key` in the safetensors header of `bytes`,
/// or what is wrong (the caller names the file).
pub(crate) fn metadata_json(bytes: &[u8], key: &str) -> Result<String, String> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| format!("safetensors: {e}"))?;
    header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(key))
        .cloned()
        .ok_or_else(|| format!("no metadata key `{key}`"))
}

/// [`metadata_json`] parsed as `T`.
pub(crate) fn metadata<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
    key: &str,
) -> Result<T, String> {
    serde_json::from_str(&metadata_json(bytes, key)?).map_err(|e| format!("metadata: {e}"))
}
