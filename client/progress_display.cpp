#include "progress_display.h"

#include <unistd.h>
#include <cstdio>

namespace angiomesh::cli {

ProgressDisplay::ProgressDisplay(bool quiet) : terminal_(isatty(STDERR_FILENO) != 0), quiet_(quiet) {}

void ProgressDisplay::stage_started(const std::string& stage, int number, int count) {
  stage_ = stage;
  number_ = number;
  count_ = count;
  last_decile_ = -1;
  if (quiet_) return;
  if (terminal_) draw(0, "");
  else std::fprintf(stderr, "[%d/%d] %s: started\n", number, count, stage.c_str());
}

void ProgressDisplay::progress(const std::string& stage, double fraction, std::string_view message) {
  if (quiet_ || stage != stage_) return;
  if (terminal_) {
    const auto now = std::chrono::steady_clock::now();
    if (now - last_draw_ < std::chrono::milliseconds(100)) return;
    last_draw_ = now;
    draw(fraction, message);
    return;
  }
  const int decile = static_cast<int>(fraction * 10);
  if (decile <= last_decile_) return;
  last_decile_ = decile;
  std::fprintf(stderr, "[%d/%d] %s: %3.0f%% %.*s\n", number_, count_, stage.c_str(), fraction * 100,
               int(message.size()), message.data());
}

void ProgressDisplay::stage_finished(const std::string& stage, double seconds,
                                     const std::string& summary) {
  if (quiet_) return;
  if (terminal_) std::fprintf(stderr, "\r\033[K");
  std::fprintf(stderr, "[%d/%d] %s: done in %.2f s%s%s\n", number_, count_, stage.c_str(), seconds,
               summary.empty() ? "" : " — ", summary.c_str());
}

void ProgressDisplay::message(const std::string& text) {
  if (quiet_) return;
  if (terminal_) std::fprintf(stderr, "\r\033[K");
  std::fprintf(stderr, "%s\n", text.c_str());
}

void ProgressDisplay::draw(double fraction, std::string_view message) {
  constexpr int kWidth = 30;
  const int filled = static_cast<int>(fraction * kWidth + 0.5);
  std::string bar(static_cast<size_t>(filled), '#');
  bar.resize(kWidth, '.');
  std::fprintf(stderr, "\r\033[K[%d/%d] %-12s [%s] %3.0f%% %.*s", number_, count_, stage_.c_str(),
               bar.c_str(), fraction * 100, int(message.size()), message.data());
  std::fflush(stderr);
}

}  // namespace angiomesh::cli
