// Renamed frame_intake.h; kept while code outside the engine still includes this name.
#pragma once

#include "services/reward/engine/frame_intake.h"
