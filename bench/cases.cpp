#include "cases.h"

#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"

namespace angiomesh::bench {

pipeline::Input case_input(const std::string& name, const std::filesystem::path& data) {
  pipeline::Input input;
  if (name.rfind("phantom:", 0) == 0) {
    phantom::Options o;
    o.preset = phantom::parse_preset(name.substr(8));
    input.volume = std::make_shared<Volume>(phantom::generate(o).volume);
    input.path = name;
  } else {
    input.path = data / name;
  }
  return input;
}

std::shared_ptr<const Volume> normalized_volume(const pipeline::Input& input,
                                                const pipeline::Params& params) {
  std::shared_ptr<const Volume> normalized;
  pipeline::Callbacks callbacks;
  callbacks.artifact = [&](const pipeline::Artifact& a) {
    if (a.stage == "volume") normalized = a.volume;
  };
  pipeline::RunOptions options;
  options.until = "volume";
  pipeline::run(input, params, options, callbacks);
  if (!normalized) throw InvalidInput("bench", "the volume stage gave no volume");
  return normalized;
}

}  // namespace angiomesh::bench
