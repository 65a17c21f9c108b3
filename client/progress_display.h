#pragma once
// Per-stage progress for the terminal: a redrawn bar when stderr is a terminal, plain lines
// (at most one per stage per 10 %) otherwise. Used by `run` and by the remote `watch`.
#include <chrono>
#include <string>
#include <string_view>

namespace angiomesh::cli {

class ProgressDisplay {
 public:
  explicit ProgressDisplay(bool quiet = false);
  void stage_started(const std::string& stage, int number, int count);
  void progress(const std::string& stage, double fraction, std::string_view message);
  void stage_finished(const std::string& stage, double seconds, const std::string& summary);
  void message(const std::string& text);

 private:
  void draw(double fraction, std::string_view message);
  bool terminal_ = false;
  bool quiet_ = false;
  std::string stage_;
  int number_ = 0, count_ = 0;
  int last_decile_ = -1;
  std::chrono::steady_clock::time_point last_draw_{};
};

}  // namespace angiomesh::cli
