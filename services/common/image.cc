#include "services/common/image.h"
