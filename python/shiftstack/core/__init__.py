"""The in-memory layer over the Rust core: the stack, the filters' parameters, `denoise`,
tone mapping and the image metrics. Everything above builds on it; it imports nothing of
shiftstack but the compiled core and the errors."""
