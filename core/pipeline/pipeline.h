#pragma once
// The pipeline: runs the stages of DESIGN §1 in order on one input, reports progress, emits each
// stage's artifact and stops cleanly on cancellation or error. Knows nothing of gRPC or files
// beyond reading its input.
//
// Throws angiomesh::Error subclasses: InvalidInput (bad input or parameters), Cancelled,
// ResourceExhausted (over a limit), InternalError.
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/pipeline/params.h"
#include "angiomesh/util/progress.h"
#include "angiomesh/volume/volume.h"

#include <nlohmann/json.hpp>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace angiomesh::pipeline {

// One finished stage's output, as the CLI's --intermediates and the server's artifacts see it.
struct Artifact {
  enum class Kind { kMesh, kVolume, kJson };
  std::string stage;  // stage name, e.g. "isosurface"
  int number = 0;     // 1-based stage number; files are named NN-stage.ext
  Kind kind = Kind::kMesh;
  std::shared_ptr<const PolygonSoup> mesh;   // kMesh
  std::shared_ptr<const Volume> volume;      // kVolume (e.g. arrival times)
  nlohmann::json json;  // kJson: the content; kMesh: an optional companion (segments, interfaces)
};

struct StageReport {
  std::string name;
  double seconds = 0;          // wall clock
  double cpu_seconds = 0;      // process CPU time (all threads): comparable on a loaded machine
  int64_t peak_rss_bytes = 0;  // process peak RSS when the stage finished
  nlohmann::json stats;        // the stage's result statistics
};

struct Callbacks {
  std::function<void(const std::string& stage, int number, int count)> stage_started;
  std::function<void(const std::string& stage, double fraction, std::string_view message)> progress;
  std::function<void(const StageReport&)> stage_finished;
  std::function<void(const Artifact&)> artifact;
};

struct Input {
  std::filesystem::path path;        // a volume file/DICOM folder or a triangle surface; or
  std::shared_ptr<const Volume> volume;  // an already decoded volume (raw voxels), raw intensities
};

struct RunOptions {
  std::string until;  // last stage to run (a name from stage_names()); empty = all
};

struct Result {
  std::vector<StageReport> stages;
  std::string last_stage;
  std::shared_ptr<const PolygonSoup> mesh;  // the last mesh produced (final mesh when complete)
  nlohmann::json report;  // {"input","params","stages":[…],"result":{…mesh report…}}
};

// The stages this build runs, in order ("volume", "levelset", "isosurface", …).
std::vector<std::string> stage_names();

Result run(const Input& input, const Params& params, const RunOptions& options = {},
           const Callbacks& callbacks = {}, const CancelToken& cancel = {});

}  // namespace angiomesh::pipeline
