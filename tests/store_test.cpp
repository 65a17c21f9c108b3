// The durable job store on its own (server/store.h, SQLite in WAL mode): queue order,
// idempotency, limits, events, paging, deletion rules and what survives closing and reopening.
#include "store.h"

#include "angiomesh/util/error.h"
#include "support/test_support.h"

#include <gtest/gtest.h>

namespace angiomesh::server {
namespace {

using testing::TempDir;

JobRecord job(const std::string& id, int priority = 0, const std::string& key = "",
              const std::string& fingerprint = "fp") {
  JobRecord j;
  j.id = id;
  j.priority = priority;
  j.idempotency_key = key;
  j.fingerprint = fingerprint;
  j.spec = "spec-" + id;
  j.labels = {{"site", id == "b" ? "north" : "south"}};
  return j;
}

auto event_of(const std::string& what) {
  return [what](const JobRecord& j) { return what + ":" + j.id; };
}

TEST(SqliteStore, ClaimsByPriorityThenInSubmissionOrder) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  for (const auto& [id, priority] :
       std::vector<std::pair<std::string, int>>{{"a", 0}, {"b", 5}, {"c", 5}, {"d", 0}})
    store->submit(job(id, priority), "queued", 100);
  EXPECT_EQ(store->queue_position(*store->get("a")), 2);
  std::vector<std::string> order;
  while (auto claimed = store->claim(1000, event_of("started"))) {
    EXPECT_EQ(claimed->first.state, JobState::kRunning);
    EXPECT_EQ(claimed->first.attempts, 1);
    EXPECT_EQ(claimed->first.started_ms, 1000);
    order.push_back(claimed->first.id);
  }
  EXPECT_EQ(order, (std::vector<std::string>{"b", "c", "a", "d"}));
  EXPECT_EQ(store->count(JobState::kRunning), 4);
  EXPECT_EQ(store->queue_position(*store->get("a")), -1) << "a running job has no queue position";
}

TEST(SqliteStore, SameKeyAndContentIsTheSameJobOtherContentIsRefused) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  const auto first = store->submit(job("a", 0, "key-1", "fp-1"), "queued", 100);
  EXPECT_FALSE(first.existing);
  const auto again = store->submit(job("b", 0, "key-1", "fp-1"), "queued", 100);
  EXPECT_TRUE(again.existing);
  EXPECT_EQ(again.job.id, "a");
  EXPECT_THROW(store->submit(job("c", 0, "key-1", "fp-2"), "queued", 100), InvalidInput);
  EXPECT_FALSE(store->get("c"));
}

TEST(SqliteStore, RefusesSubmissionsOverTheQueueLimit) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  store->submit(job("a"), "queued", 2);
  store->submit(job("b"), "queued", 2);
  EXPECT_THROW(store->submit(job("c"), "queued", 2), ResourceExhausted);
  store->claim(1, event_of("started"));
  EXPECT_NO_THROW(store->submit(job("c"), "queued", 2)) << "a running job leaves the queue";
}

TEST(SqliteStore, EventsAreNumberedInOrderAndPaged) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  store->submit(job("a"), "queued", 100);
  for (int i = 0; i < 5; ++i) store->append_event("a", "progress " + std::to_string(i));
  const int64_t last = store->last_sequence("a");
  const auto all = store->events_since("a", 0, 100);
  ASSERT_EQ(all.size(), 6u);
  EXPECT_EQ(all.front().payload, "queued");
  EXPECT_EQ(all.back().sequence, last);
  for (size_t i = 1; i < all.size(); ++i) EXPECT_GT(all[i].sequence, all[i - 1].sequence);
  const auto page = store->events_since("a", all[1].sequence, 2);
  ASSERT_EQ(page.size(), 2u);
  EXPECT_EQ(page[0].payload, "progress 1");
  EXPECT_TRUE(store->events_since("a", last, 10).empty());
}

TEST(SqliteStore, ListsByStateAndLabelWithPaging) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  for (const char* id : {"a", "b", "c", "d"}) store->submit(job(id), "queued", 100);
  store->claim(1, event_of("started"));  // a
  JobFilter queued;
  queued.states = {JobState::kQueued};
  EXPECT_EQ(store->list(queued).size(), 3u);
  JobFilter north;
  north.labels = {{"site", "north"}};
  const auto b = store->list(north);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].id, "b");
  JobFilter page;
  page.limit = 2;
  const auto first = store->list(page);
  ASSERT_EQ(first.size(), 2u);
  page.before_order = first.back().order;
  const auto second = store->list(page);
  ASSERT_EQ(second.size(), 2u);
  for (const auto& j : second)
    for (const auto& k : first) EXPECT_NE(j.id, k.id) << "pages do not overlap";
}

TEST(SqliteStore, KeepsEverythingAcrossReopeningAndRecoversRunningJobs) {
  TempDir dir;
  {
    auto store = open_sqlite_store(dir / "jobs.db");
    store->submit(job("a"), "queued", 100);
    store->submit(job("b"), "queued", 100);
    auto claimed = store->claim(5, event_of("started"));
    ASSERT_TRUE(claimed);
    JobRecord done = claimed->first;
    done.state = JobState::kSucceeded;
    done.finished_ms = 9;
    store->update(done, std::string("finished"));
    store->add_artifact({done.id, "isosurface", 3, 1, "a/03-isosurface.ply", 42, "abc"}, "artifact");
    store->claim(10, event_of("started"));  // b is RUNNING when the "process" ends
  }
  auto store = open_sqlite_store(dir / "jobs.db");
  const auto a = store->get("a");
  ASSERT_TRUE(a);
  EXPECT_EQ(a->state, JobState::kSucceeded);
  EXPECT_EQ(a->spec, "spec-a");
  ASSERT_EQ(store->artifacts("a").size(), 1u);
  EXPECT_EQ(store->artifacts("a")[0].sha256, "abc");
  EXPECT_EQ(store->events_since("a", 0, 100).back().payload, "artifact");
  EXPECT_EQ(store->get("b")->state, JobState::kRunning);
  EXPECT_EQ(store->recover(false, 20, event_of("requeued")), 1);
  EXPECT_EQ(store->get("b")->state, JobState::kQueued);
  EXPECT_EQ(store->count(JobState::kRunning), 0) << "nothing is left RUNNING";
  EXPECT_EQ(store->events_since("b", 0, 100).back().payload, "requeued:b");
}

TEST(SqliteStore, RecoveryCanFailInterruptedJobsInstead) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  store->submit(job("a"), "queued", 100);
  store->claim(1, event_of("started"));
  EXPECT_EQ(store->recover(true, 2, event_of("failed")), 1);
  EXPECT_EQ(store->get("a")->state, JobState::kFailed);
}

TEST(SqliteStore, RemovesFinishedJobsButNotRunningOnes) {
  TempDir dir;
  auto store = open_sqlite_store(dir / "jobs.db");
  store->submit(job("a"), "queued", 100);
  store->claim(1, event_of("started"));
  try {
    store->remove("a");
    FAIL() << "a running job was removed";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), ErrorCode::kFailedPrecondition);
  }
  JobRecord done = *store->get("a");
  done.state = JobState::kCancelled;
  store->update(done, std::nullopt);
  EXPECT_TRUE(store->remove("a"));
  EXPECT_FALSE(store->get("a"));
  EXPECT_TRUE(store->events_since("a", 0, 10).empty());
  EXPECT_FALSE(store->remove("a")) << "removing a missing job says so";
}

}  // namespace
}  // namespace angiomesh::server
