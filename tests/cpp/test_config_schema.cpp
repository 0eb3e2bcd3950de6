// The config schemas (for_each_field of Prior, OptimiserConfig, SamplerConfig and
// MeasureConfig) list every data member: a field added to a struct but not to its schema
// would be invisible to the Python bindings and to serialised configs, so these tests fail.
// Two independent checks: the visited members tile the struct's bytes (gaps only where
// alignment forces padding), and their number equals the number of members counted by
// aggregate initialisation (which catches a small member hidden in another's padding).
#include <gtest/gtest.h>
#include <lensmc/measure.hpp>
#include <lensmc/optimiser.hpp>
#include <lensmc/prior.hpp>
#include <lensmc/tempered_sampler.hpp>

#include <algorithm>
#include <cstddef>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

namespace {

struct Field {
  std::string name, doc;
  std::size_t offset = 0, size = 0, align = 0;
};

template <class T>
std::vector<Field> schema_fields() {
  static const T object{};
  std::vector<Field> fields;
  T::for_each_field([&](const char* name, auto member, const char* doc) {
    using Member = std::remove_reference_t<decltype(object.*member)>;
    const auto* base = reinterpret_cast<const unsigned char*>(&object);
    const auto* at = reinterpret_cast<const unsigned char*>(&(object.*member));
    fields.push_back({name, doc, static_cast<std::size_t>(at - base), sizeof(Member),
                      alignof(Member)});
  });
  return fields;
}

std::size_t round_up(std::size_t n, std::size_t align) { return (n + align - 1) / align * align; }

/// Converts to anything: T{AnyField{}, ...} compiles for up to as many members as T has.
struct AnyField {
  template <class U>
  operator U() const;  // declared only: used in unevaluated contexts
};

template <class T, class... A>
constexpr auto brace_initialisable(int) -> decltype(T{std::declval<A>()...}, true) {
  return true;
}
template <class T, class... A>
constexpr bool brace_initialisable(...) {
  return false;
}

/// Number of data members of the aggregate T.
template <class T, class... A>
constexpr std::size_t member_count() {
  if constexpr (brace_initialisable<T, A..., AnyField>(0))
    return member_count<T, A..., AnyField>();
  else
    return sizeof...(A);
}

template <class T>
void expect_schema_covers() {
  static_assert(std::is_aggregate_v<T>, "the member count needs an aggregate");
  std::vector<Field> fields = schema_fields<T>();
  ASSERT_FALSE(fields.empty());
  EXPECT_EQ(fields.size(), member_count<T>()) << "a data member is missing from the schema";
  std::set<std::string> names;
  for (const Field& f : fields) {
    EXPECT_TRUE(names.insert(f.name).second) << "duplicate name " << f.name;
    EXPECT_GT(f.doc.size(), 10u) << f.name << " has no docstring";
  }
  std::sort(fields.begin(), fields.end(),
            [](const Field& a, const Field& b) { return a.offset < b.offset; });
  std::size_t end = 0;
  for (const Field& f : fields) {
    EXPECT_EQ(f.offset, round_up(end, f.align))
        << "bytes [" << end << ", " << f.offset << ") before " << f.name
        << " are not padding: a member is missing from the schema";
    end = f.offset + f.size;
  }
  EXPECT_EQ(sizeof(T), round_up(end, alignof(T))) << "members after the last visited one";
}

}  // namespace

TEST(ConfigSchema, PriorListsEveryField) { expect_schema_covers<lensmc::Prior>(); }
TEST(ConfigSchema, OptimiserConfigListsEveryField) {
  expect_schema_covers<lensmc::OptimiserConfig>();
}
TEST(ConfigSchema, SamplerConfigListsEveryField) { expect_schema_covers<lensmc::SamplerConfig>(); }
TEST(ConfigSchema, MeasureConfigListsEveryField) { expect_schema_covers<lensmc::MeasureConfig>(); }

// The checks above must be able to fail: a struct with a member left out of its schema.
namespace {
struct Incomplete {
  double a = 1;
  bool b = false;
  bool hidden = false;  // in the padding between `b` and `c`: only the member count sees it
  int c = 0;
  template <class V>
  static void for_each_field(V&& visit) {
    visit("a", &Incomplete::a, "the first field, listed");
    visit("b", &Incomplete::b, "the second field, listed");
    visit("c", &Incomplete::c, "the fourth field, listed");
  }
};
struct IncompleteAtEnd {
  double a = 1;
  double missing = 2;
  template <class V>
  static void for_each_field(V&& visit) {
    visit("a", &IncompleteAtEnd::a, "the first field, listed");
  }
};
}  // namespace

TEST(ConfigSchema, TheChecksDetectAMissingField) {
  EXPECT_EQ(member_count<Incomplete>(), 4u);
  const std::vector<Field> padded = schema_fields<Incomplete>();
  ASSERT_EQ(padded.size(), 3u);
  EXPECT_EQ(padded[2].offset, round_up(padded[1].offset + padded[1].size, padded[2].align));
  const std::vector<Field> end = schema_fields<IncompleteAtEnd>();
  ASSERT_EQ(end.size(), 1u);
  EXPECT_NE(sizeof(IncompleteAtEnd), round_up(end[0].offset + end[0].size, 8));
}
