#include "services/reward/nn/encoders.h"

#include <ATen/Context.h>
#include <ATen/Functions.h>
#include <torch/nn/functional/activation.h>
#include <torch/nn/functional/pooling.h>
#include <torch/nn/modules/pooling.h>

namespace ar3l::reward::nn {
namespace F = torch::nn::functional;

namespace {

torch::nn::Conv2d Conv(int64_t in, int64_t out, int64_t kernel, int64_t stride, int64_t padding = 0,
                       bool bias = true) {
  return torch::nn::Conv2d(
      torch::nn::Conv2dOptions(in, out, kernel).stride(stride).padding(padding).bias(bias));
}

// BasicBlock: two 3x3 convs with batch norm and an identity (or 1x1 projection) shortcut.
class BasicBlockImpl : public torch::nn::Module {
 public:
  BasicBlockImpl(int64_t in, int64_t out, int64_t stride) {
    conv1_ = register_module("conv1", Conv(in, out, 3, stride, 1, false));
    bn1_ = register_module("bn1", torch::nn::BatchNorm2d(out));
    conv2_ = register_module("conv2", Conv(out, out, 3, 1, 1, false));
    bn2_ = register_module("bn2", torch::nn::BatchNorm2d(out));
    if (stride != 1 || in != out) {
      down_conv_ = register_module("down_conv", Conv(in, out, 1, stride, 0, false));
      down_bn_ = register_module("down_bn", torch::nn::BatchNorm2d(out));
    }
  }
  torch::Tensor forward(torch::Tensor x) {
    torch::Tensor y = F::relu(bn1_(conv1_(x)));
    y = bn2_(conv2_(y));
    torch::Tensor shortcut = down_conv_ ? down_bn_(down_conv_(x)) : x;
    return F::relu(y + shortcut);
  }

 private:
  torch::nn::Conv2d conv1_{nullptr}, conv2_{nullptr}, down_conv_{nullptr};
  torch::nn::BatchNorm2d bn1_{nullptr}, bn2_{nullptr}, down_bn_{nullptr};
};
TORCH_MODULE(BasicBlock);

}  // namespace

CnnEncoderImpl::CnnEncoderImpl(int input_width, int input_height) {
  conv1_ = register_module("conv1", Conv(3, 16, 5, 3));
  conv2_ = register_module("conv2", Conv(16, 32, 3, 2));
  conv3_ = register_module("conv3", Conv(32, 64, 3, 2));
  conv4_ = register_module("conv4", Conv(64, 128, 3, 2));
  output_dim_ = 128LL * CnnOutputSide(input_width) * CnnOutputSide(input_height);
}

torch::Tensor CnnEncoderImpl::forward(torch::Tensor images) {
  torch::Tensor x = F::relu(conv1_(images));
  x = F::relu(conv2_(x));
  x = F::relu(conv3_(x));
  x = F::relu(conv4_(x));
  return x.flatten(1);
}

ResNet18EncoderImpl::ResNet18EncoderImpl() {
  stem_conv_ = register_module("stem_conv", Conv(3, 64, 7, 2, 3, false));
  stem_bn_ = register_module("stem_bn", torch::nn::BatchNorm2d(64));
  torch::nn::Sequential layers;
  int64_t in = 64;
  for (int64_t out : {64, 128, 256, 512}) {
    const int64_t stride = out == 64 ? 1 : 2;
    layers->push_back(BasicBlock(in, out, stride));
    layers->push_back(BasicBlock(out, out, 1));
    in = out;
  }
  layers_ = register_module("layers", layers);
}

torch::Tensor ResNet18EncoderImpl::forward(torch::Tensor images) {
  torch::Tensor x = F::relu(stem_bn_(stem_conv_(images)));
  x = F::max_pool2d(x, F::MaxPool2dFuncOptions(3).stride(2).padding(1));
  x = layers_->forward(x);
  return x.mean({2, 3});  // global average pool -> [N, 512]
}

bool PackedCnnEncoder::Supported() { return at::hasMKLDNN(); }

bool PackedCnnEncoder::Supported(InferencePrecision precision) {
  if (!Supported()) return false;
  if (precision == InferencePrecision::kFp32) return true;
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512bf16");
}

namespace {

c10::ScalarType PackedType(InferencePrecision precision) {
  return precision == InferencePrecision::kBf16 ? torch::kBFloat16 : torch::kFloat32;
}

}  // namespace

PackedCnnEncoder::PackedCnnEncoder(const CnnEncoderImpl& encoder, InferencePrecision precision) {
  torch::NoGradGuard no_grad;
  const c10::ScalarType type = PackedType(precision);
  for (const auto& conv : encoder.convs()) {
    const int64_t stride = conv->options.stride()->at(0);
    torch::Tensor weight = at::mkldnn_reorder_conv2d_weight(conv->weight.detach().to_mkldnn(type),
                                                            /*padding=*/{0, 0}, {stride, stride},
                                                            /*dilation=*/{1, 1}, /*groups=*/1);
    // The bias stays fp32: oneDNN adds it to its fp32 accumulator before rounding to bf16.
    layers_.push_back({std::move(weight), conv->bias.detach().to_mkldnn(), stride});
  }
}

torch::Tensor PackedCnnEncoder::ToPacked(const torch::Tensor& images,
                                         InferencePrecision precision) {
  return images.contiguous().to_mkldnn(PackedType(precision));
}

torch::Tensor PackedCnnEncoder::forward(const torch::Tensor& packed_images) const {
  torch::Tensor x = packed_images;
  for (const Layer& layer : layers_) {
    x = at::relu(at::mkldnn_convolution(x, layer.weight, layer.bias, /*padding=*/{0, 0},
                                        {layer.stride, layer.stride}, /*dilation=*/{1, 1},
                                        /*groups=*/1));
  }
  return x.to_dense(torch::kFloat32).flatten(1);
}

FusedCnnEncoders::FusedCnnEncoders(const std::vector<const CnnEncoderImpl*>& members,
                                   InferencePrecision precision)
    : members_(static_cast<int>(members.size())) {
  torch::NoGradGuard no_grad;
  const c10::ScalarType type = PackedType(precision);
  for (size_t layer = 0; layer < 4; ++layer) {
    std::vector<torch::Tensor> weights, biases;
    int64_t stride = 1;
    for (const CnnEncoderImpl* member : members) {
      const torch::nn::Conv2d conv = member->convs()[layer];  // convs() returns a copy
      stride = conv->options.stride()->at(0);
      weights.push_back(conv->weight.detach());
      biases.push_back(conv->bias.detach());
    }
    // Out channels stacked member by member: one conv for the first layer (all members read
    // the image), grouped convs after it (member m's channels feed only member m's).
    const int64_t groups = layer == 0 ? 1 : members_;
    torch::Tensor weight = at::mkldnn_reorder_conv2d_weight(
        torch::cat(weights).contiguous().to_mkldnn(type), /*padding=*/{0, 0}, {stride, stride},
        /*dilation=*/{1, 1}, groups);
    layers_.push_back(
        {std::move(weight), torch::cat(biases).contiguous().to_mkldnn(), stride, groups});
  }
}

torch::Tensor FusedCnnEncoders::forward(const torch::Tensor& packed_images) const {
  torch::Tensor x = packed_images;
  for (const Layer& layer : layers_) {
    x = at::mkldnn_convolution(x, layer.weight, layer.bias, /*padding=*/{0, 0},
                               {layer.stride, layer.stride}, /*dilation=*/{1, 1}, layer.groups);
    at::relu_(x);
  }
  return x.to_dense(torch::kFloat32);
}

torch::Tensor FusedCnnEncoders::MemberFeatures(const torch::Tensor& fused, int member) const {
  const int64_t channels = fused.size(1) / members_;
  // Contiguous: as a view its rows are members x apart, and the GEMM of the heads then took
  // another path for full 16-row chunks than for padded ones (other bits for the same frame in
  // passes of other sizes).
  return fused.slice(1, member * channels, (member + 1) * channels).flatten(1).contiguous();
}

std::shared_ptr<EncoderImpl> MakeEncoder(const ModelConfig& config) {
  if (config.backbone == Backbone::kResNet18) return std::make_shared<ResNet18EncoderImpl>();
  return std::make_shared<CnnEncoderImpl>(config.input_width, config.input_height);
}

}  // namespace ar3l::reward::nn
