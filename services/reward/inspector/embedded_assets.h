// The inspector page's files, built into the binary (embed_assets.cmake turns the files of
// assets/ into byte arrays), so the server needs nothing installed beside it and nothing from
// the internet.
#pragma once

#include <string_view>

namespace ar3l::reward::inspector {

struct EmbeddedAsset {
  std::string_view name;  // "index.html", "app.js", "style.css"
  std::string_view bytes;
};

// nullptr for a name that is not built in.
const EmbeddedAsset* FindEmbeddedAsset(std::string_view name);

// The content type of an asset file by its extension.
const char* AssetContentType(std::string_view name);

}  // namespace ar3l::reward::inspector
