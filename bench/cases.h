#pragma once
// Benchmark cases, shared by angiomesh-bench and angiomesh-itk-baseline: a phantom by name or a
// file under the data folder, and the volume normalised as the pipeline's first stage gives it.
#include "angiomesh/pipeline/pipeline.h"

#include <filesystem>
#include <memory>
#include <string>

namespace angiomesh::bench {

// "phantom:NAME" (generated here) or a path relative to `data` (not read yet; it may not exist).
pipeline::Input case_input(const std::string& name, const std::filesystem::path& data);

// Stage 1 alone on `input`: the normalised volume the level set marches on.
std::shared_ptr<const Volume> normalized_volume(const pipeline::Input& input,
                                                const pipeline::Params& params);

}  // namespace angiomesh::bench
