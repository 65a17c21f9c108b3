#pragma once
// A fixed-size array of trivially copyable T that starts all-zero without touching its memory:
// calloc hands out zero pages lazily, so a volume-sized array costs only the pages a stage
// actually visits (a level set over 2 % of a 17 M-voxel volume touches 2 % of the pages).
#include <cstddef>
#include <cstdlib>
#include <new>
#include <type_traits>
#include <utility>

namespace angiomesh {

template <class T>
class ZeroedArray {
  static_assert(std::is_trivially_copyable_v<T>);

 public:
  ZeroedArray() = default;
  explicit ZeroedArray(size_t size) : size_(size) {
    data_ = static_cast<T*>(std::calloc(size == 0 ? 1 : size, sizeof(T)));
    if (!data_) throw std::bad_alloc();
  }
  ZeroedArray(ZeroedArray&& o) noexcept
      : data_(std::exchange(o.data_, nullptr)), size_(std::exchange(o.size_, 0)) {}
  ZeroedArray& operator=(ZeroedArray&& o) noexcept {
    std::swap(data_, o.data_);
    std::swap(size_, o.size_);
    return *this;
  }
  ZeroedArray(const ZeroedArray&) = delete;
  ZeroedArray& operator=(const ZeroedArray&) = delete;
  ~ZeroedArray() { std::free(data_); }

  T& operator[](size_t n) { return data_[n]; }
  const T& operator[](size_t n) const { return data_[n]; }
  size_t size() const { return size_; }
  T* data() { return data_; }
  const T* data() const { return data_; }

 private:
  T* data_ = nullptr;
  size_t size_ = 0;
};

}  // namespace angiomesh
